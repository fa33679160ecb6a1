"""Build the sample shot into samples/head_turn/ (generated on demand, not checked in).

    python samples/build_sample.py [FOLDER]
    usdhair resolve samples/head_turn/shot.usda -o samples/head_turn/hair.usdc
    PXR_PLUGINPATH_NAME=$(usdhair plugin-path) usdview samples/head_turn/shot_hair.usda
"""

import sys
from pathlib import Path

from usdhair import sample

folder = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "head_turn"
print(sample.build(folder))
