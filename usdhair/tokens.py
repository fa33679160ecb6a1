"""Every schema name of usdhair, in one place (no pxr import).

These identifiers are the public USD contract (see DESIGN.md, "USD contract"):
tools and stages outside this repo author them. ``tests/test_schema.py``
checks them against ``usdhair/plugin/generatedSchema.usda`` both ways.
"""

# Applied API schemas
GUIDES_API = "HairGuidesAPI"
INTERPOLATION_API = "HairInterpolationAPI"

# HairGuidesAPI properties
CLUMP_ID = "primvars:hair:clumpId"
CLUMP_CURVES = "hair:clumpCurves"
CLUMP_VALUE = "primvars:hair:clumpValue"
CLUMP_FALLOFF = "primvars:hair:clumpFalloff"
MAP_CLUMP_VALUE = "hair:map:clumpValue"
WEIGHTS = "hair:weights"
CONNECTIVITY = "hair:connectivity"

# HairInterpolationAPI properties
GUIDES = "hair:guides"
SCALP = "hair:scalp"
CLUMP_BLEND = "primvars:hair:clumpBlend"
BREAK_MIN = "hair:breakDistance:min"
BREAK_MAX = "hair:breakDistance:max"
MAP_CLUMP_BLEND = "hair:map:clumpBlend"
MAP_BREAK_DISTANCE = "hair:map:breakDistance"
COLLIDERS = "hair:colliders"
COLLISION_FALLOFF = "hair:collision:falloff"
COLLISION_OFFSET = "hair:collision:offset"
COLLISION_BAND = "hair:collision:band"
COLLISION_MAX_ITERATIONS = "hair:collision:maxIterations"
BINDING_GUIDES = "primvars:hair:binding:guides"
BINDING_WEIGHTS = "primvars:hair:binding:weights"
BINDING_SCALP_VERTICES = "primvars:hair:binding:scalpVertices"
BINDING_SCALP_WEIGHTS = "primvars:hair:binding:scalpWeights"

GUIDES_API_PROPERTIES = (
    CLUMP_ID,
    CLUMP_CURVES,
    CLUMP_VALUE,
    CLUMP_FALLOFF,
    MAP_CLUMP_VALUE,
    WEIGHTS,
    CONNECTIVITY,
    BINDING_SCALP_VERTICES,
    BINDING_SCALP_WEIGHTS,
)

INTERPOLATION_API_PROPERTIES = (
    GUIDES,
    SCALP,
    CLUMP_BLEND,
    BREAK_MIN,
    BREAK_MAX,
    MAP_CLUMP_BLEND,
    MAP_BREAK_DISTANCE,
    COLLIDERS,
    COLLISION_FALLOFF,
    COLLISION_OFFSET,
    COLLISION_BAND,
    COLLISION_MAX_ITERATIONS,
    BINDING_GUIDES,
    BINDING_WEIGHTS,
    BINDING_SCALP_VERTICES,
    BINDING_SCALP_WEIGHTS,
)


# The UsdValidation validators (usdhair/validation.py), declared in the generated plugInfo.json
# so that USD finds them by keyword and loads them lazily: name "usdhair:<key>", doc.
VALIDATION_KEYWORD = "usdhair"
VALIDATORS = {
    "GuidesRelationship": "hair:guides on a HairInterpolationAPI prim resolves to one BasisCurves with HairGuidesAPI.",
    "CurveVertexCounts": "Guides and render curves: curveVertexCounts authored, at least 2 CVs a curve, the same on "
                         "every frame (no changing time samples).",
    "InstanceProxy": "A render prim is not inside an instance, where the output layer's overs cannot reach.",
    "PrimvarLengths": "clumpId, clumpValue, clumpFalloff (guides), clumpBlend and the binding (render), the skin "
                      "binding (both): length fits interpolation.",
    "ClumpCurves": "hair:clumpCurves: indices in range, no duplicates, each clump curve's id shared by some other guide.",
    "BreakDistances": "hair:breakDistance:min/max: >= 0 and min <= max, at default time and at every time sample.",
    "Weights": "hair:weights: one triple per (connectivity triangle, guide CV), finite and >= 0, at every time sample.",
    "Colliders": "hair:colliders resolve to Meshes (or prims with Meshes under them) that have faces and finite points.",
    "Connectivity": "hair:connectivity targets a triangles-only Mesh whose faceVertexIndices are guide indices.",
    "FinitePoints": "Render and guide points: one per CV and finite, at default time and at every time sample.",
    "Sublayers": "Every sublayer of the stage's root layer (and theirs) exists and opens.",
    "ResolvedOutput": "A usdhair output layer: its time metadata matches the shot's; points and extent sampled on every "
                      "frame.",
}
