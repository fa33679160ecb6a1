"""The codeless usdhair schema: generated files, registration, the contract."""

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

# Register the plugin before anything else touches USD (usd-core builds its
# schema registry once). ``import usdhair`` does this itself; the explicit,
# idempotent call keeps this module independent of import order.
import usdhair
from usdhair import plugin as hair_plugin

hair_plugin.register()

from pxr import Plug, Sdf, Usd, UsdGeom  # noqa: E402

from usdhair import schema_gen, tokens  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE_DIR = REPO_ROOT / "usdhair"
GENERATED_SCHEMA = hair_plugin.PLUGIN_DIR / "generatedSchema.usda"

# name -> (type name, fallback, interpolation); fallback None = no fallback,
# interpolation None = no interpolation metadata. Relationships have type
# "rel". Values are the contract in DESIGN.md.
GUIDES_CONTRACT = {
    tokens.CLUMP_ID: ("int[]", None, "uniform"),
    tokens.CLUMP_CURVES: ("int[]", None, None),
    tokens.CLUMP_VALUE: ("float[]", [0.0], "constant"),
    tokens.CLUMP_FALLOFF: ("float[]", [1.0], "constant"),
    tokens.MAP_CLUMP_VALUE: ("asset", None, None),
    tokens.WEIGHTS: ("float3[]", None, None),
    tokens.CONNECTIVITY: ("rel", None, None),
    tokens.BINDING_SCALP_VERTICES: ("int3[]", None, "uniform"),
    tokens.BINDING_SCALP_WEIGHTS: ("float3[]", None, "uniform"),
}
INTERPOLATION_CONTRACT = {
    tokens.GUIDES: ("rel", None, None),
    tokens.SCALP: ("rel", None, None),
    tokens.CLUMP_BLEND: ("float[]", [0.0], "constant"),
    tokens.BREAK_MIN: ("float", 0.0, None),
    tokens.BREAK_MAX: ("float", 0.0, None),
    tokens.MAP_CLUMP_BLEND: ("asset", None, None),
    tokens.MAP_BREAK_DISTANCE: ("asset", None, None),
    tokens.COLLIDERS: ("rel", None, None),
    tokens.COLLISION_FALLOFF: ("float", 0.25, None),
    tokens.COLLISION_OFFSET: ("float", 0.0, None),
    tokens.COLLISION_BAND: ("float", 0.5, None),
    tokens.COLLISION_MAX_ITERATIONS: ("int", 8, None),
    tokens.BINDING_GUIDES: ("int3[]", None, "uniform"),
    tokens.BINDING_WEIGHTS: ("float3[]", None, "uniform"),
    tokens.BINDING_SCALP_VERTICES: ("int3[]", None, "uniform"),
    tokens.BINDING_SCALP_WEIGHTS: ("float3[]", None, "uniform"),
}
CONTRACTS = {
    tokens.GUIDES_API: (tokens.GUIDES_API_PROPERTIES, GUIDES_CONTRACT),
    tokens.INTERPOLATION_API: (tokens.INTERPOLATION_API_PROPERTIES,
                               INTERPOLATION_CONTRACT),
}


def _token_constants():
    """The schema's names in tokens.py (the validators' keyword lives there too, but is no schema name)."""
    return {k: v for k, v in vars(tokens).items()
            if k.isupper() and isinstance(v, str) and not k.startswith("VALIDATION")}


def _stage_with_curves():
    stage = Usd.Stage.CreateInMemory()
    curves = UsdGeom.BasisCurves.Define(stage, "/Hair").GetPrim()
    return stage, curves


# (a) generated files are up to date -----------------------------------------

needs_schema_source = pytest.mark.skipif(
    not schema_gen.SCHEMA_USDA.is_file(),
    reason="schema/schema.usda not present (installed package, no checkout)")


@needs_schema_source
def test_generated_files_are_not_stale(tmp_path):
    schema_gen.generate(tmp_path)
    for name in schema_gen.GENERATED_FILES:
        fresh = (tmp_path / name).read_bytes()
        shipped = (hair_plugin.PLUGIN_DIR / name).read_bytes()
        assert fresh == shipped, (
            "usdhair/plugin/%s is stale: run `python -m usdhair.schema_gen` "
            "and commit the result" % name)


@needs_schema_source
def test_generation_is_deterministic(tmp_path):
    schema_gen.generate(tmp_path / "a")
    schema_gen.generate(tmp_path / "b")
    for name in schema_gen.GENERATED_FILES:
        assert (tmp_path / "a" / name).read_bytes() == \
            (tmp_path / "b" / name).read_bytes()


def test_plug_info_is_a_filled_codeless_resource_plugin():
    text = (hair_plugin.PLUGIN_DIR / "plugInfo.json").read_text()
    assert "@PLUG_INFO_" not in text
    body = "".join(line for line in text.splitlines(keepends=True)
                   if not line.lstrip().startswith("#"))
    entry, validators = json.loads(body)["Plugins"]
    assert (validators["Type"], validators["Name"]) == ("python", "usdhair")  # tests/test_validation.py loads it
    assert set(validators["Info"]["Validators"]) == {"keywords", *tokens.VALIDATORS}
    assert entry["Name"] == "usdhairSchema"
    assert entry["Type"] == "resource"
    assert entry["Root"] == "."
    assert entry["ResourcePath"] == "."
    assert not entry.get("LibraryPath")
    types = entry["Info"]["Types"]
    assert {t["schemaIdentifier"] for t in types.values()} == {
        tokens.GUIDES_API, tokens.INTERPOLATION_API}
    for t in types.values():
        assert t["schemaKind"] == "singleApplyAPI"
        assert t["apiSchemaCanOnlyApplyTo"] == ["BasisCurves"]


# registration ----------------------------------------------------------------

def test_register_is_idempotent():
    hair_plugin.register()
    hair_plugin.register()
    plug = Plug.Registry().GetPluginWithName(schema_gen.SCHEMA_PLUGIN_NAME)
    assert plug is not None
    assert Path(plug.resourcePath).resolve() == hair_plugin.PLUGIN_DIR


# (b) applying the schemas -----------------------------------------------------

@pytest.mark.parametrize("api", [tokens.GUIDES_API, tokens.INTERPOLATION_API])
def test_apply_api_on_basis_curves(api):
    _, curves = _stage_with_curves()
    assert curves.CanApplyAPI(api)
    assert curves.ApplyAPI(api) is True
    assert api in curves.GetAppliedSchemas()
    assert curves.HasAPI(api)


def test_apply_both_apis_on_one_prim():
    _, curves = _stage_with_curves()
    assert curves.ApplyAPI(tokens.GUIDES_API)
    assert curves.ApplyAPI(tokens.INTERPOLATION_API)
    assert curves.GetAppliedSchemas() == [tokens.GUIDES_API,
                                          tokens.INTERPOLATION_API]


# (c) the registry reports the contract ---------------------------------------

@pytest.mark.parametrize("api", sorted(CONTRACTS))
def test_prim_definition_matches_contract(api):
    names, contract = CONTRACTS[api]
    assert set(names) == set(contract)
    prim_def = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(api)
    assert prim_def is not None
    assert sorted(prim_def.GetPropertyNames()) == sorted(names)
    for name, (type_name, fallback, interpolation) in contract.items():
        spec = prim_def.GetSchemaPropertySpec(name)
        assert spec, name
        if type_name == "rel":
            assert prim_def.GetRelationshipDefinition(name), name
            assert not prim_def.GetAttributeDefinition(name), name
        else:
            attr_spec = prim_def.GetSchemaAttributeSpec(name)
            assert attr_spec, name
            assert str(attr_spec.typeName) == type_name, name
            value = prim_def.GetAttributeFallbackValue(name)
            if fallback is None:
                assert value is None, name
            elif type_name.endswith("[]"):
                assert list(value) == fallback, name
            else:
                assert value == pytest.approx(fallback), name
                assert type(value) is type(fallback), name
        assert prim_def.GetPropertyMetadata(name, "interpolation") == \
            interpolation, name


def test_applied_prim_exposes_fallbacks_and_interpolation():
    _, curves = _stage_with_curves()
    curves.ApplyAPI(tokens.GUIDES_API)
    curves.ApplyAPI(tokens.INTERPOLATION_API)
    assert list(curves.GetAttribute(tokens.CLUMP_VALUE).Get()) == [0.0]
    assert list(curves.GetAttribute(tokens.CLUMP_FALLOFF).Get()) == [1.0]
    assert list(curves.GetAttribute(tokens.CLUMP_BLEND).Get()) == [0.0]
    assert curves.GetAttribute(tokens.COLLISION_FALLOFF).Get() == \
        pytest.approx(0.25)
    assert curves.GetAttribute(tokens.COLLISION_MAX_ITERATIONS).Get() == 8
    assert curves.GetAttribute(tokens.CLUMP_ID).Get() is None
    assert curves.GetRelationship(tokens.GUIDES)
    primvars = UsdGeom.PrimvarsAPI(curves)
    assert primvars.GetPrimvar(tokens.CLUMP_ID).GetInterpolation() == "uniform"
    assert primvars.GetPrimvar(tokens.CLUMP_VALUE).GetInterpolation() == \
        "constant"
    assert primvars.GetPrimvar(tokens.BINDING_GUIDES).GetInterpolation() == \
        "uniform"
    # Nothing is authored just by applying the schemas.
    assert not curves.GetAttribute(tokens.CLUMP_VALUE).HasAuthoredValue()


# (d) apply restrictions --------------------------------------------------------

@pytest.mark.parametrize("api", [tokens.GUIDES_API, tokens.INTERPOLATION_API])
def test_cannot_apply_to_mesh(api):
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/Mesh").GetPrim()
    result = mesh.CanApplyAPI(api)
    assert not result
    assert "BasisCurves" in result.whyNot


# (e) one source of truth for names ----------------------------------------------

def test_tokens_and_generated_schema_agree():
    text = GENERATED_SCHEMA.read_text()
    constants = _token_constants()
    for const, value in constants.items():
        assert value in text, "%s = %r not in generatedSchema.usda" % (
            const, value)

    layer = Sdf.Layer.OpenAsAnonymous(str(GENERATED_SCHEMA))
    classes = {prim.name: prim for prim in layer.rootPrims}
    assert set(classes) == {tokens.GUIDES_API, tokens.INTERPOLATION_API}
    values = set(constants.values())
    for api, (names, _) in CONTRACTS.items():
        generated = {prop.name for prop in classes[api].properties}
        assert generated == set(names), api
        assert len(names) == len(set(names)), api
        assert generated <= values
    # Every constant is a schema or a property of one.
    all_props = {p.name for c in classes.values() for p in c.properties}
    assert values == set(classes) | all_props


def test_name_modules_do_not_import_pxr():
    for path in (PACKAGE_DIR / "tokens.py", PACKAGE_DIR / "schema_gen.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [node.module or ""]
            else:
                continue
            assert not any(m == "pxr" or m.startswith("pxr.") for m in mods), \
                path.name


# (f) PXR_PLUGINPATH_NAME alone is enough --------------------------------------

_CHILD_SCRIPT = r"""
import sys
from pxr import Usd, UsdGeom
assert "usdhair" not in sys.modules
stage = Usd.Stage.CreateInMemory()
prim = UsdGeom.BasisCurves.Define(stage, "/Hair").GetPrim()
assert prim.ApplyAPI("HairGuidesAPI")
assert prim.ApplyAPI("HairInterpolationAPI")
assert prim.GetAppliedSchemas() == ["HairGuidesAPI", "HairInterpolationAPI"]
d = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("HairInterpolationAPI")
assert d.GetAttributeFallbackValue("hair:collision:maxIterations") == 8
print("ok")
"""


def _child_env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("PXR_PLUGINPATH_NAME", "PYTHONPATH")}
    env.update(extra)
    return env


def test_plugin_path_env_var_alone_registers(tmp_path):
    env = _child_env(PXR_PLUGINPATH_NAME=str(hair_plugin.PLUGIN_DIR))
    proc = subprocess.run([sys.executable, "-c", _CHILD_SCRIPT], env=env,
                          cwd=str(tmp_path), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_without_plugin_the_schemas_are_unknown(tmp_path):
    # Guards the test above: the schemas do not come from anywhere else.
    script = ("from pxr import Usd\n"
              "print(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition("
              "'HairGuidesAPI') is None)\n")
    proc = subprocess.run([sys.executable, "-c", script], env=_child_env(),
                          cwd=str(tmp_path), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True"


@pytest.mark.skipif(not (PACKAGE_DIR / "__init__.py").exists(),
                    reason="usdhair/__init__.py not written yet")
def test_import_usdhair_registers_in_fresh_process(tmp_path):
    script = ("import usdhair\n"
              "from pxr import Usd, UsdGeom\n"
              "s = Usd.Stage.CreateInMemory()\n"
              "p = UsdGeom.BasisCurves.Define(s, '/Hair').GetPrim()\n"
              "assert p.ApplyAPI('HairGuidesAPI')\n"
              "assert 'HairGuidesAPI' in p.GetAppliedSchemas()\n"
              "print('ok')\n")
    env = _child_env(PYTHONPATH=str(REPO_ROOT))
    proc = subprocess.run([sys.executable, "-c", script], env=env,
                          cwd=str(tmp_path), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_schema_reference_doc_is_current():
    """docs/reference/schema.md is generated from schema.usda: regenerate with `python -m usdhair.schema_doc`."""
    from usdhair import schema_doc

    if not schema_gen.SCHEMA_USDA.exists():
        pytest.skip("schema/schema.usda not present (running from an installed wheel)")
    assert schema_doc.DOC_PATH.read_text() == schema_doc.reference_markdown(), \
        "docs/reference/schema.md is stale: regenerate it with `python -m usdhair.schema_doc`"
