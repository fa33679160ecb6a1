"""Regenerate the codeless schema plugin from ``schema/schema.usda``.

``python -m usdhair.schema_gen`` rewrites the shipped copies in
``usdhair/plugin/`` (``plugInfo.json`` and ``generatedSchema.usda``);
``tests/test_schema.py`` fails when they are stale.

usdGenSchema runs in a subprocess (``python -m pxr.Usd.usdGenSchema``, which
needs jinja2), so this module never imports pxr itself: the parent process's
schema registry is left untouched. The output is deterministic: running twice
gives byte-identical files.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from . import tokens

REPO_ROOT = Path(__file__).resolve().parent.parent
SCHEMA_USDA = REPO_ROOT / "schema" / "schema.usda"
SHIPPED_DIR = Path(__file__).resolve().parent / "plugin"

PLUGIN_NAME = "usdhair"  # the python plugin: the package, with its validators
SCHEMA_PLUGIN_NAME = "usdhairSchema"  # the codeless schema resource plugin
GENERATED_FILES = ("plugInfo.json", "generatedSchema.usda")

# Environment variables that would let already-registered plugins (e.g. a
# previously generated usdhair plugin) leak into usdGenSchema's own registry.
_PLUGIN_ENV_VARS = ("PXR_PLUGINPATH_NAME",)


def _run_usd_gen_schema(schema: Path, out_dir: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in _PLUGIN_ENV_VARS}
    cmd = [sys.executable, "-m", "pxr.Usd.usdGenSchema", "-q",
           str(schema), str(out_dir)]
    proc = subprocess.run(cmd, env=env, cwd=str(out_dir),
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            "usdGenSchema failed on %s (exit %d):\n%s%s"
            % (schema, proc.returncode, proc.stdout, proc.stderr))


def _fill_plug_info(text: str) -> str:
    """Fill usdGenSchema's ``@PLUG_INFO_...@`` placeholders for a codeless
    resource plugin whose plugInfo.json sits next to generatedSchema.usda."""
    header = [line for line in text.splitlines(keepends=True)
              if line.lstrip().startswith("#")]
    body = "".join(line for line in text.splitlines(keepends=True)
                   if not line.lstrip().startswith("#"))
    info = json.loads(body)
    plugins = info.get("Plugins", [])
    if len(plugins) != 1:
        raise RuntimeError("expected exactly one plugin in generated "
                           "plugInfo.json, found %d" % len(plugins))
    plugin = plugins[0]
    plugin.pop("LibraryPath", None)  # codeless: no shared library
    plugin["Name"] = SCHEMA_PLUGIN_NAME
    plugin["Root"] = "."
    plugin["ResourcePath"] = "."
    plugin["Type"] = "resource"
    # A python plugin that declares the validators: UsdValidation finds them by keyword and
    # imports the `usdhair` package (which registers their code) only when one is asked for.
    validators = {"keywords": [tokens.VALIDATION_KEYWORD]}
    for name, doc in tokens.VALIDATORS.items():
        validators[name] = {"doc": doc, "keywords": [tokens.VALIDATION_KEYWORD]}
    plugins.append({"Type": "python", "Name": PLUGIN_NAME, "Root": "..", "LibraryPath": "", "ResourcePath": ".",
                    "Info": {"Validators": validators}})
    content = "".join(header) + json.dumps(
        info, indent=4, sort_keys=True, separators=(",", ": ")) + "\n"
    if "@PLUG_INFO_" in content:
        raise RuntimeError("unfilled placeholder left in plugInfo.json")
    return content


def generate(out_dir, schema=SCHEMA_USDA) -> list[Path]:
    """Run usdGenSchema on ``schema`` and write ``plugInfo.json`` and
    ``generatedSchema.usda`` into ``out_dir`` (created if needed).

    Returns the paths written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    schema = Path(schema).resolve()
    if not schema.is_file():
        raise FileNotFoundError(
            "schema source %s not found: schema_gen runs from a source "
            "checkout of usdhair" % schema)
    with tempfile.TemporaryDirectory(prefix="usdhair_schema_gen_") as tmp:
        tmp = Path(tmp)
        _run_usd_gen_schema(schema, tmp)
        plug_info = _fill_plug_info(
            (tmp / "plugInfo.json").read_text(encoding="utf-8"))
        generated = (tmp / "generatedSchema.usda").read_bytes()

    written = []
    for name, data in (("plugInfo.json", plug_info.encode("utf-8")),
                       ("generatedSchema.usda", generated)):
        path = out_dir / name
        path.write_bytes(data)
        written.append(path)
    return written


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    out_dir = Path(argv[0]) if argv else SHIPPED_DIR
    for path in generate(out_dir):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
