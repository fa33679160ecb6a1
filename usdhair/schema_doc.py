"""Render docs/reference/schema.md, the schema reference, from schema/schema.usda.

``python -m usdhair.schema_doc`` rewrites docs/reference/schema.md; a test fails when it is stale.
"""

import sys

from pxr import Sdf

from .schema_gen import REPO_ROOT, SCHEMA_USDA

DOC_PATH = REPO_ROOT / "docs" / "reference" / "schema.md"


def _one_line(text):
    return " ".join((text or "").split())


def reference_markdown(schema=SCHEMA_USDA):
    """The reference page: one table per API schema, one row per property."""
    layer = Sdf.Layer.OpenAsAnonymous(str(schema))
    lines = ["# Schema reference", "",
             "Every property of the two applied API schemas, for looking one up: its type, interpolation, fallback "
             "and meaning. Generated from `schema/schema.usda` by `python -m usdhair.schema_doc`; do not edit. "
             "How to use them: the how-to guides (`docs/index.md`).", ""]
    for prim in layer.rootPrims:
        if prim.name == "GLOBAL":
            continue
        applies = prim.customData.get("apiSchemaCanOnlyApplyTo", [])
        lines += [f"## `{prim.name}`", "", _one_line(prim.documentation), "",
                  f"Applied API schema; applies only to: {', '.join(applies)}.", "",
                  "| property | type | interpolation | fallback | meaning |", "|---|---|---|---|---|"]
        for prop in prim.properties:
            if isinstance(prop, Sdf.RelationshipSpec):
                kind, interp, fallback = "relationship", "", ""
            else:
                kind = str(prop.typeName)
                interp = prop.GetInfo("interpolation") if prop.HasInfo("interpolation") else ""
                fallback = "" if prop.default is None else str(list(prop.default) if hasattr(prop.default, "__len__") else prop.default)
            lines.append(f"| `{prop.name}` | `{kind}` | {interp} | {fallback} | {_one_line(prop.documentation)} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None):
    DOC_PATH.write_text(reference_markdown())
    print(DOC_PATH)
    return 0


if __name__ == "__main__":
    sys.exit(main())
