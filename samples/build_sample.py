"""Build the sample shots (generated on demand, not checked in):
samples/head_turn/ (the head turn of the quick start) and samples/shoulders/ (long hair
on shrugging shoulders, for collision resolution).

    python samples/build_sample.py [FOLDER]     # FOLDER/head_turn and FOLDER/shoulders
    usdhair resolve samples/head_turn/shot.usda -o samples/head_turn/hair.usdc
    usdhair resolve samples/shoulders/shot.usda -o samples/shoulders/hair.usdc --stats samples/shoulders/stats.json
    PXR_PLUGINPATH_NAME=$(usdhair plugin-path) usdview samples/head_turn/shot_hair.usda
    PXR_PLUGINPATH_NAME=$(usdhair plugin-path) usdview samples/shoulders/shot_hair.usda
"""

import sys
from pathlib import Path

from usdhair import sample

root = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent
print(sample.build(root / "head_turn"))
print(sample.build_shoulders(root / "shoulders"))
