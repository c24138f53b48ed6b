"""Materials that travel: the Fresnel terms of the interchange shading models, the
UsdPreviewSurface specification's statements one by one, MaterialX documents referenced by
stages, and fitted layers written with three surface outputs and read back through each.

The renders here are small paired comparisons (same seed, mirror-symmetric halves of one
image); the Mitsuba comparison of a metallic-workflow gold with Mitsuba's Au is in
`test_gold_matches_mitsuba_au_within_the_fresnel_difference`.
"""

from __future__ import annotations

import textwrap

import jax.numpy as jnp
import MaterialX as mx
import numpy as np
import pytest
from conftest import mtlx_document, mtlx_material

from brdf import GGX, Conductor, GeneralizedSchlick, Lambertian, ScaledFresnel, Schlick, Sum
from brdf.surfaces import SHADING_MODELS, open_pbr, preview, standard_surface
from common import mtlx
from renderer.usd import load_stage

MU = jnp.asarray([1.0, 0.8, 0.5, 1.0 / 7.0, 0.05, 0.0])


def write(tmp_path, text, name="stage.usda"):
    path = tmp_path / name
    path.write_text("#usda 1.0\n(\n    metersPerUnit = 1\n    upAxis = \"Y\"\n)\n"
                    + textwrap.dedent(text))
    return path


def f(x):
    return np.asarray(x, dtype=np.float64)


# ---------------------------------------------------------------------------------------
# Fresnel terms
# ---------------------------------------------------------------------------------------


def test_generalized_schlick_curve():
    f0, f90 = np.array([0.9, 0.5, 0.04]), np.array([1.0, 0.7, 0.5])
    m = 1.0 - f(MU)[:, None]
    # F82 = 1: the two-colour Schlick curve; F90 = 1: Schlick itself.
    np.testing.assert_allclose(f(GeneralizedSchlick(f0, f90)(MU)), f0 + (f90 - f0) * m**5,
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(f(GeneralizedSchlick(f0)(MU)), f(Schlick(f0)(MU)), atol=1e-7)
    # F0 = F90: flat.
    np.testing.assert_allclose(f(GeneralizedSchlick(f0, f0)(MU)), np.broadcast_to(f0, (6, 3)),
                               rtol=1e-6)
    # The F82 tint: F(1/7) is the Schlick value times the tint; F(1) = F0, F(0) = F90.
    tint = np.array([0.6, 0.9, 1.0])
    tinted = f(GeneralizedSchlick(f0, f90, tint)(MU))
    np.testing.assert_allclose(tinted[3], tint * (f0 + (f90 - f0) * (6 / 7) ** 5), rtol=1e-5)
    np.testing.assert_allclose(tinted[[0, 5]], [f0, f90], rtol=1e-6)
    # A weight on F0 and F90 scales the whole curve.
    np.testing.assert_allclose(f(GeneralizedSchlick(0.3 * f0, 0.3 * f90, tint)(MU)),
                               0.3 * tinted, rtol=1e-5, atol=1e-7)
    with pytest.raises(ValueError, match="f90"):
        GeneralizedSchlick(f0, 1.5)


def test_artistic_ior_is_materialx_gulbrandsen():
    r, g = np.array([0.95, 0.64, 0.54]), np.array([1.0, 0.5, 0.0])
    conductor = Conductor.from_artistic_ior(r, g)
    np.testing.assert_allclose(f(conductor.normal_reflectance()), r, rtol=1e-5)
    # Edge colour 0: n = n_max, where k = 0 (a dielectric of reflectance r).
    sqrt_r = np.sqrt(r[2])
    assert float(conductor.eta[2]) == pytest.approx((1 + sqrt_r) / (1 - sqrt_r), rel=1e-5)
    assert float(conductor.k[2]) == pytest.approx(1e-3, abs=1e-3)
    # A brighter edge colour reflects more at grazing angles.
    edges = [f(Conductor.from_artistic_ior(r, np.full(3, e))(jnp.asarray(0.2)))
             for e in (0.0, 0.5, 1.0)]
    assert (edges[0] < edges[1]).all() and (edges[1] < edges[2]).all()
    scaled = ScaledFresnel(conductor, np.full(3, 0.25, np.float32))
    np.testing.assert_allclose(f(scaled(MU)), 0.25 * f(conductor(MU)), rtol=1e-6)


# ---------------------------------------------------------------------------------------
# UsdPreviewSurface: the specification's statements, through the stage reader
# ---------------------------------------------------------------------------------------

PREVIEW_STAGE = """
def Scope "M"
{{
{materials}
}}
{meshes}
"""


def preview_records(tmp_path, cases: dict[str, str]):
    """Load one quad per case, bound to a UsdPreviewSurface with the case's inputs."""
    materials, meshes = [], []
    for i, (name, inputs) in enumerate(cases.items()):
        materials.append(f"""
    def Material "{name}"
    {{
        token outputs:surface.connect = </M/{name}/s.outputs:surface>
        def Shader "s"
        {{
            uniform token info:id = "UsdPreviewSurface"
            {inputs}
            token outputs:surface
        }}
    }}""")
        meshes.append(f"""
def Mesh "q{i}" (prepend apiSchemas = ["MaterialBindingAPI"])
{{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    point3f[] points = [({i}, 0, 0), ({i + 1}, 0, 0), ({i}, 1, 0)]
    rel material:binding = </M/{name}>
}}""")
    text = PREVIEW_STAGE.format(materials="".join(materials), meshes="".join(meshes))
    scene, warnings = load_stage(write(tmp_path, text))
    return {r.name.split("/")[-1]: r for r in scene.materials}, warnings


def lobes(model):
    return model.lobes if isinstance(model, Sum) else (model,)


def specular_curve(model, index=-1):
    speculars = [lobe for lobe in lobes(model) if isinstance(lobe, GGX)]
    return f(speculars[index].fresnel(MU))


def schlick(f0, f90):
    return f0 + (f90 - f0) * (1.0 - f(MU)[:, None]) ** 5


D = np.array([1.0, 0.78, 0.34])


def test_preview_surface_statements(tmp_path):
    d = "color3f inputs:diffuseColor = (1.0, 0.78, 0.34)"
    records, warnings = preview_records(tmp_path, {
        "metal": f"{d}\n float inputs:metallic = 1\n float inputs:roughness = 0.5477",
        "dielectric": f"{d}\n float inputs:metallic = 0\n float inputs:ior = 2.0",
        "between": f"{d}\n float inputs:metallic = 0.3",
        "specular": (f"{d}\n int inputs:useSpecularWorkflow = 1\n float inputs:metallic = 1\n"
                     " color3f inputs:specularColor = (0.2, 0.3, 0.4)"),
        "coat": f"{d}\n float inputs:clearcoat = 0.6\n float inputs:clearcoatRoughness = 0.2",
        "defaults": "",
        "opacity": "float inputs:opacity = 0.5",
    })
    r15 = 0.04  # ((1 - 1.5) / (1 + 1.5))²: the default ior

    # "If metallic is 1, then both F0 and edge F90 reflectivity will simply be the Albedo":
    # no diffuse lobe, a flat Fresnel curve equal to diffuseColor; roughness² is α.
    (metal,) = lobes(records["metal"].model)
    np.testing.assert_allclose(f(metal.fresnel(MU)), np.broadcast_to(D, (6, 3)), rtol=1e-6)
    assert float(metal.alpha_u) == pytest.approx(0.5477**2, rel=1e-5)

    # "If metallic is 0, then Albedo is ignored in the calculation of F0 and F90; F0 is derived
    # from ior via ((1-ior)/(1+ior))^2 and F90 is white": the diffuse lobe carries the albedo.
    dielectric = records["dielectric"].model
    np.testing.assert_allclose(f(lobes(dielectric)[0].albedo), D, rtol=1e-6)
    np.testing.assert_allclose(specular_curve(dielectric), schlick(np.full(3, 1 / 9), 1.0),
                               rtol=1e-5)

    # "In between, we interpolate": F0 = lerp(R, d, m), F90 = lerp(1, d, m), diffuse d (1 - m).
    between = records["between"].model
    np.testing.assert_allclose(f(lobes(between)[0].albedo), D * 0.7, rtol=1e-6)
    np.testing.assert_allclose(specular_curve(between),
                               schlick(r15 + (D - r15) * 0.3, 1 + (D - 1) * 0.3), rtol=1e-5)

    # Specular workflow: "the color at 0 incidence ... Edge color is assumed white"; the
    # diffuse lobe is diffuseColor, metallic plays no part.
    specular = records["specular"].model
    np.testing.assert_allclose(f(lobes(specular)[0].albedo), D, rtol=1e-6)
    np.testing.assert_allclose(specular_curve(specular), schlick(np.array([0.2, 0.3, 0.4]), 1.0),
                               rtol=1e-5)

    # Clearcoat: "second specular lobe amount. The color is white", its F0 from ior; the
    # amount weights the whole lobe; its roughness is clearcoatRoughness.
    coat = records["coat"].model
    assert len(lobes(coat)) == 3
    np.testing.assert_allclose(specular_curve(coat), 0.6 * schlick(np.full(3, r15), 1.0),
                               rtol=1e-5)
    assert float(lobes(coat)[-1].alpha_u) == pytest.approx(0.04, rel=1e-5)

    # Defaults: diffuseColor 0.18, metallic 0, roughness 0.5, ior 1.5 (F0 = 0.04), no coat.
    defaults = records["defaults"].model
    assert len(lobes(defaults)) == 2
    np.testing.assert_allclose(f(lobes(defaults)[0].albedo), 0.18, rtol=1e-6)
    np.testing.assert_allclose(specular_curve(defaults), schlick(np.full(3, r15), 1.0), rtol=1e-5)
    assert float(lobes(defaults)[1].alpha_u) == pytest.approx(0.25)
    assert any("opacity < 1" in w and "/M/opacity/s" in w for w in warnings), warnings


def test_preview_surface_module_matches_the_reader():
    surface = preview.to_brdf({"diffuseColor": D, "metallic": 1.0, "roughness": 0.5})
    f0, f90 = preview.fresnel_colors({"diffuseColor": D, "metallic": 1.0})
    np.testing.assert_allclose(f0, D)
    np.testing.assert_allclose(f90, D)
    assert isinstance(surface.model, GGX) and surface.notes == ()
    clipped = preview.to_brdf({"diffuseColor": (1.5, 0.2, -0.1), "metallic": 2.0})
    assert any("diffuseColor" in n for n in clipped.notes)
    assert any("metallic" in n for n in clipped.notes)


# ---------------------------------------------------------------------------------------
# MaterialX shading models
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("node", list(SHADING_MODELS))
def test_defaults_are_the_materialx_nodedefs(node):
    nodedef = mtlx.libraries().getNodeDef(f"ND_{node}_surfaceshader")
    for name, value in SHADING_MODELS[node].DEFAULTS.items():
        declared = nodedef.getActiveInput(name)
        assert declared is not None, f"{node} has no input {name}"
        expected = mtlx.parse_value(declared.getType(), declared.getValueString())
        np.testing.assert_allclose(np.asarray(value, np.float64), np.asarray(expected, np.float64),
                                   err_msg=f"{node}.{name}")


def test_open_pbr_metal_is_the_f82_schlick():
    base, tint = np.array([0.9, 0.6, 0.3]), np.array([0.8, 0.9, 1.0])
    surface = open_pbr.to_brdf({"base_metalness": 1.0, "base_color": base, "specular_color": tint,
                                "specular_roughness": 0.4, "specular_roughness_anisotropy": 0.5})
    (metal,) = lobes(surface.model)
    np.testing.assert_allclose(f(metal.fresnel(MU)), f(GeneralizedSchlick(base, 1.0, tint)(MU)),
                               rtol=1e-5)
    alpha_x = 0.16 * np.sqrt(2 / (1 + 0.25))
    assert (float(metal.alpha_u), float(metal.alpha_v)) == pytest.approx((alpha_x, 0.5 * alpha_x))
    # The default dielectric: diffuse base 0.8 and Schlick of F0(1.5); a coat adds a lobe and
    # darkens the base; unsupported features are noted.
    plain = open_pbr.to_brdf({})
    np.testing.assert_allclose(f(lobes(plain.model)[0].albedo), 0.8, rtol=1e-6)
    np.testing.assert_allclose(specular_curve(plain.model), schlick(np.full(3, 0.04), 1.0),
                               rtol=1e-5)
    coated = open_pbr.to_brdf({"coat_weight": 1.0, "transmission_weight": 0.5, "fuzz_weight": 1.0})
    assert len(lobes(coated.model)) == 3
    assert (f(lobes(coated.model)[0].albedo) < 0.8 * 0.5).all()
    assert {"transmission", "fuzz"} <= {n.split()[0] for n in coated.notes}


def test_standard_surface_metal_is_the_artistic_conductor():
    surface = standard_surface.to_brdf({"metalness": 1.0, "base_color": (0.95, 0.64, 0.54),
                                        "specular_color": (1.0, 0.9, 0.8)})
    (metal,) = lobes(surface.model)
    expected = Conductor.from_artistic_ior(np.array([0.95, 0.64, 0.54]), np.array([1.0, 0.9, 0.8]))
    np.testing.assert_allclose(f(metal.fresnel(MU)), f(expected(MU)), rtol=1e-5)
    half = standard_surface.to_brdf({"metalness": 0.5})
    assert len(lobes(half.model)) == 3
    assert isinstance(lobes(half.model)[-1].fresnel, ScaledFresnel)
    assert isinstance(lobes(half.model)[0], Lambertian)


# ---------------------------------------------------------------------------------------
# Stages that reference .mtlx documents
# ---------------------------------------------------------------------------------------

LOOKS = mtlx_document("""  <nodegraph name="NG_wood">
    <image name="grain" type="color3">
      <input name="file" type="filename" value="wood.png" />
    </image>
    <output name="out" type="color3" nodename="grain" />
  </nodegraph>
""" + "\n".join([
    mtlx_material("M_gold", "open_pbr_surface", """\
    <input name="base_color" type="color3" value="0.9, 0.6, 0.3" />
    <input name="base_metalness" type="float" value="1" />
    <input name="specular_roughness" type="float" value="0.4" />""", shader="SR_gold"),
    mtlx_material("M_wood", "standard_surface", """\
    <input name="base_color" type="color3" nodegraph="NG_wood" output="out" />
    <input name="specular_roughness" type="float" value="0.6" />""", shader="SR_wood"),
    mtlx_material("M_plastic", "UsdPreviewSurface", """\
    <input name="diffuseColor" type="color3" value="0.1, 0.2, 0.8" />
    <input name="roughness" type="float" value="0.3" />""", shader="SR_plastic"),
]))

INVALID = mtlx_document(mtlx_material(
    "M_odd", "open_pbr_surface", '    <input name="no_such_input" type="float" value="1" />',
    shader="SR_odd"))

ASSET = """
def Xform "Piece" (
    variants = {{ string look = "gold" }}
    prepend variantSets = "look"
)
{{
    def Mesh "body" (prepend apiSchemas = ["MaterialBindingAPI"])
    {{
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
        rel material:binding = </Piece/Look>
    }}
    variantSet "look" = {{
        "gold" {{
            def Material "Look" (prepend references = @./looks/looks.mtlx@</MaterialX/Materials/M_gold>) {{}}
        }}
        "wood" {{
            def Material "Look" (prepend references = @./looks/looks.mtlx@</MaterialX/Materials/M_wood>) {{}}
        }}
    }}
}}
"""

ROOT = """
def Xform "Board"
{{
    def "Pawn" (prepend references = @./asset.usda@</Piece>) {{}}
    def "Rook" (
        prepend references = @./asset.usda@</Piece>
        variants = {{ string look = "wood" }}
    ) {{}}
}}
def Scope "MaterialX" (references = @./looks/looks.mtlx@</MaterialX>) {{}}
def Material "Odd" (references = @./odd.mtlx@</MaterialX/Materials/M_odd>) {{}}
def Material "Missing" (references = @./missing.mtlx@</MaterialX/Materials/M>) {{}}
def Material "Broken" (references = @./broken.mtlx@</MaterialX/Materials/M>) {{}}
{meshes}
"""


def test_stage_loads_the_materialx_materials_it_references(tmp_path):
    (tmp_path / "looks").mkdir()
    (tmp_path / "looks" / "looks.mtlx").write_text(LOOKS)
    (tmp_path / "odd.mtlx").write_text(INVALID)
    (tmp_path / "broken.mtlx").write_text("<materialx version=")
    write(tmp_path, ASSET.format(), "asset.usda")
    meshes = "".join(f"""
def Mesh "t{i}" (prepend apiSchemas = ["MaterialBindingAPI"])
{{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    point3f[] points = [({i}, 2, 0), ({i + 1}, 2, 0), ({i}, 3, 0)]
    rel material:binding = <{target}>
}}""" for i, target in enumerate(["/MaterialX/Materials/M_plastic", "/Odd", "/Missing",
                                   "/Broken"]))
    scene, warnings = load_stage(write(tmp_path, ROOT.format(meshes=meshes)))
    by_name = {r.name: r for r in scene.materials}
    gold = by_name["/Board/Pawn/Look"]
    assert gold.source == "mtlx:open_pbr_surface"
    expected = open_pbr.to_brdf({"base_color": (0.9, 0.6, 0.3), "base_metalness": 1.0,
                                 "specular_roughness": 0.4}).model
    np.testing.assert_allclose(f(gold.model.fresnel(MU)), f(expected.fresnel(MU)), rtol=1e-6)
    # The variant's material is textured; its image file is missing, so the image node's
    # default (black) applies, as MaterialX reads it, and the file is named.
    wood = by_name["/Board/Rook/Look"]
    assert wood.source == "mtlx:standard_surface"
    assert wood.textures is not None and wood.textures.textures("diffuseColor")
    np.testing.assert_allclose(f(lobes(wood.model)[0].albedo), 0.0, atol=1e-7)
    assert any("wood.png" in w and "fallback" in w and "/Board/Rook/Look" in w for w in warnings)
    plastic = by_name["/MaterialX/Materials/M_plastic"]
    assert plastic.source == "mtlx:UsdPreviewSurface"
    np.testing.assert_allclose(f(lobes(plastic.model)[0].albedo), [0.1, 0.2, 0.8], rtol=1e-6)
    # An invalid document is read as it is, with MaterialX's message; a missing or broken one
    # leaves its material empty (displayColor), and says so.
    assert by_name["/Odd"].source == "mtlx:open_pbr_surface"
    assert any("odd.mtlx does not validate" in w and "no_such_input" in w for w in warnings)
    assert any("missing.mtlx does not exist" in w for w in warnings)
    assert any("MaterialX cannot read" in w and "broken.mtlx" in w for w in warnings)
    assert "/Missing" not in by_name and "/Broken" not in by_name


def test_document_layer_has_the_usdmtlx_layout():
    doc = mtlx.new_document()
    mx.readFromXmlString(doc, LOOKS)
    assert mtlx.validate(doc) == (True, "")
    layer = mtlx.document_layer(doc)
    from pxr import Usd, UsdShade

    stage = Usd.Stage.Open(layer)
    material = UsdShade.Material(stage.GetPrimAtPath("/MaterialX/Materials/M_wood"))
    source = material.GetSurfaceOutput("mtlx").GetConnectedSources()[0][0].source
    shader = UsdShade.Shader(source.GetPrim())
    assert shader.GetIdAttr().Get() == "ND_standard_surface_surfaceshader"
    graph_output = shader.GetInput("base_color").GetConnectedSources()[0][0].source
    assert graph_output.GetPath() == "/MaterialX/Materials/M_wood/NG_wood"
    image = stage.GetPrimAtPath("/MaterialX/Materials/M_wood/NG_wood/grain")
    assert UsdShade.Shader(image).GetIdAttr().Get() == "ND_image_color3"
    assert stage.GetPrimAtPath("/MaterialX/Shaders/SR_gold").IsA(UsdShade.Shader)


# ---------------------------------------------------------------------------------------
# Fitted layers: three outputs, usd-core's and MaterialX's checks, round trips
# ---------------------------------------------------------------------------------------

AU_LIKE = {"alpha": 0.3, "reflectivity": [0.967, 0.802, 0.324], "edge_tint": [0.759, 0.759, 0.472]}
PLASTIC = {"ggx.alpha": 0.15, "ggx.f0": [0.04, 0.04, 0.04], "lambert.albedo": [0.6, 0.3, 0.1]}


def fit_result(model, params):
    from fitting.result import FitResult

    return FitResult(model=model, params=params, losses={"log": 0.0}, loss="log", solver="lm",
                     iterations=1, status="successful", converged=True, time_compile=0.0,
                     time_run=0.0, on_bound=[], uncertainty={}, flags=[], num_samples=2048,
                     starts=1)


@pytest.fixture(scope="module")
def fitted_layer(tmp_path_factory):
    """A layer of two fits (an Au-like conductor, a plastic) written with their samples
    (2048 uniform pairs of the fitted models themselves)."""
    from fitting import plans
    from fitting.samples import Samples
    from fitting.usd_export import write_material_layer

    fits = {"gold": fit_result("ggx-conductor", AU_LIKE), "plastic": fit_result("ggx+lambert", PLASTIC)}
    plan = plans.uniform(2048)
    wi, wo = plan.wi.astype(np.float32), plan.wo.astype(np.float32)
    samples = {name: Samples(plan.wi, plan.wo, f(r.brdf().eval(wi, wo)), plan.weight)
               for name, r in fits.items()}
    directory = tmp_path_factory.mktemp("fitted")
    write_material_layer(fits, directory / "fitted.usda", samples)
    return directory / "fitted.usda", fits


def test_fitted_layer_has_three_outputs_and_passes_the_checks(fitted_layer):
    from pxr import Usd, UsdShade

    from fitting.usd_export import schema_errors

    path, fits = fitted_layer
    stage = Usd.Stage.Open(str(path))
    for name, fit in fits.items():
        material = UsdShade.Material(stage.GetPrimAtPath(f"/Materials/{name}"))
        ids = {}
        for context in ("", "brdf", "mtlx"):
            source = material.GetSurfaceOutput(context).GetConnectedSources()[0][0].source
            ids[context] = UsdShade.Shader(source.GetPrim()).GetIdAttr().Get()
        assert ids == {"": "UsdPreviewSurface", "brdf": f"brdf:{fit.model}",
                       "mtlx": "ND_open_pbr_surface_surfaceshader"}
        data = material.GetPrim().GetCustomData()["brdf"]
        assert data["source"] == name and data["losses"]["log"] == 0.0
        for model in ("UsdPreviewSurface", "open_pbr_surface", "standard_surface"):
            approximation = data["approximations"][model]
            assert approximation["reference"] == "samples"
            assert np.isfinite(approximation["log"]) and approximation["log"] >= 0
        # A stand-in that the shading model holds exactly has no loss to speak of.
        if name == "plastic":
            for model in ("UsdPreviewSurface", "open_pbr_surface", "standard_surface"):
                assert data["approximations"][model]["log"] < 1e-10, model
        # The mtlx surface is a variant: OpenPBR by default, Standard Surface on request.
        variants = material.GetPrim().GetVariantSets().GetVariantSet("mtlxSurface")
        assert variants.GetVariantNames() == ["open_pbr_surface", "standard_surface"]
        assert variants.GetVariantSelection() == "open_pbr_surface"
    # usd-core's validators (Sdr input types of UsdPreviewSurface, encapsulation, ...).
    assert schema_errors(path) == []
    # The MaterialX document beside the layer passes MaterialX's own validate().
    doc = mtlx.read_document(path.with_suffix(".mtlx"))
    assert mtlx.validate(doc) == (True, "")
    assert sorted(m.getName() for m in doc.getMaterialNodes()) == [
        "gold", "gold_standard_surface", "plastic", "plastic_standard_surface"]


def test_standard_surface_export_round_trips(fitted_layer, tmp_path):
    """The `standard_surface` variant of each fitted material, read back by the renderer
    through the `mtlx` context, has the inputs of the `.mtlx` document's
    `<name>_standard_surface` material and the model `brdf.surfaces.standard_surface` makes
    of them; the `.mtlx` material referenced alone reads the same."""
    from brdf.surfaces import standard_surface

    path, fits = fitted_layer
    doc = mtlx.read_document(path.with_suffix(".mtlx"))
    rng = np.random.default_rng(5)
    v = rng.normal(size=(2, 128, 3))
    v[..., 2] = np.abs(v[..., 2]) + 0.05
    wi, wo = (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)
    for name in fits:
        written = mtlx.node_inputs(doc.getNode(f"SR_{name}_standard_surface"))
        assert written["metalness"] in (0.0, 1.0)
        expected = standard_surface.to_brdf(written).model
        for label, reference in (
                ("usd", f'@{path}@</Materials/{name}> (variants = {{string mtlxSurface = '
                        f'"standard_surface"}})'),
                ("mtlx", f'@{path.with_suffix(".mtlx")}@</MaterialX/Materials/'
                         f'{name}_standard_surface>')):
            target, _, variant = reference.partition(" (")
            stage = tmp_path / f"{name}_{label}.usda"
            stage.write_text(f"""#usda 1.0
def Material "Look" (
    prepend references = {target}
    {variant[:-1] if variant else ""}
)
{{
}}
def Mesh "Quad" (prepend apiSchemas = ["MaterialBindingAPI"])
{{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    rel material:binding = </Look>
}}
""")
            record = next(r for r in load_stage(stage, render_contexts=("mtlx",)).scene.materials
                          if r.name == "/Look")
            assert record.source == "mtlx:standard_surface", (name, label)
            for key, value in written.items():
                np.testing.assert_allclose(record.inputs[key], value, rtol=1e-6,
                                           err_msg=f"{name} {label} {key}")
            np.testing.assert_allclose(f(record.model.eval(wi, wo)), f(expected.eval(wi, wo)),
                                       rtol=1e-5, atol=1e-7)


def test_schema_errors_can_fail(fitted_layer, tmp_path):
    from fitting.usd_export import schema_errors

    path, _ = fitted_layer
    broken = tmp_path / "broken.usda"
    broken.write_text(path.read_text().replace("color3f inputs:diffuseColor",
                                               "float3 inputs:diffuseColor"))
    errors = schema_errors(broken)
    assert errors and all("diffuseColor" in e and "ShaderSdrCompliance" in e for e in errors)


ROUND_TRIP_ROWS = [("gold", "preview"), ("gold", "mtlx"), ("plastic", "preview"),
                   ("plastic", "mtlx")]
ROUND_TRIP_BOUND = {("gold", "preview"): 0.09, ("gold", "mtlx"): 0.08,
                    ("plastic", "preview"): 0.01, ("plastic", "mtlx"): 0.01}
"""Largest relative difference of a region's mean, per channel, between a stand-in and the
exact fit in `test_fitted_layer_round_trip_through_each_output` (docs/materials.md: measured
7.4 % and 6.5 % in blue for the Au-like conductor at 70°, 0.3 % for the plastic)."""


def round_trip_stage(directory):
    """Four rows of two quads mirror-symmetric about x = 0, a camera and a distant light in
    the plane x = 0 at 70° from the wall's normal (the light mirrored): a left pixel and its
    mirror image see the same geometry."""
    looks, meshes = [], []
    for j, (name, via) in enumerate(ROUND_TRIP_ROWS):
        for side, x0, x1 in (("L", -1.0, -0.02), ("R", 0.02, 1.0)):
            look = f"{name}_{via}_{side}"
            y0, y1 = -1.2 + j * 0.6 + 0.02, -1.2 + (j + 1) * 0.6 - 0.02
            looks.append(f'    def Material "{look}" (prepend references = '
                         f'@./fitted.usda@</Materials/{name}>) {{}}')
            meshes.append(f"""
def Mesh "{look}" (prepend apiSchemas = ["MaterialBindingAPI"])
{{
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [0, 1, 2, 3]
    point3f[] points = [({x0}, {y0}, 0), ({x1}, {y0}, 0), ({x1}, {y1}, 0), ({x0}, {y1}, 0)]
    uniform token subdivisionScheme = "none"
    rel material:binding = </Looks/{look}>
}}""")
    text = """
def Camera "cam"
{
    float focalLength = 35
    float horizontalAperture = 20
    float verticalAperture = 20
    double3 xformOp:translate = (0, -2.8191, 1.0261)
    float3 xformOp:rotateXYZ = (70, 0, 0)
    uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]
}
def DistantLight "Sun"
{
    float inputs:intensity = 10000
    float3 xformOp:rotateXYZ = (-70, 0, 0)
    uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
}
def Scope "Looks"
{
""" + "\n".join(looks) + "\n}\n" + "".join(meshes)
    return write(directory, text, "round_trip.usda")


def test_fitted_layer_round_trip_through_each_output(fitted_layer):
    """Read back through `brdf` (exact, to float32), the universal UsdPreviewSurface and the
    MaterialX OpenPBR output; one render in the project's renderer holds the exact fit on the
    left and a stand-in on the mirrored right of each row."""
    import dataclasses

    from renderer import trace
    from renderer.compare.regions import pixel_regions
    from renderer.rendering import RenderOptions, render

    path, fits = fitted_layer
    stage_path = round_trip_stage(path.parent)
    loads = {context: load_stage(stage_path, render_contexts=(context,))
             for context in ("brdf", "", "mtlx")}
    for context, (_, warnings) in loads.items():
        assert not [w for w in warnings if "/Looks" in w], (context, warnings)
    exact = loads["brdf"].scene
    rng = np.random.default_rng(3)
    v = rng.normal(size=(2, 256, 3))
    v[..., 2] = np.abs(v[..., 2]) + 0.05
    wi, wo = (v / np.linalg.norm(v, axis=-1, keepdims=True)).astype(np.float32)
    for record in exact.materials:
        assert record.source == f"brdf:{fits[record.name.split('/')[-1].split('_')[0]].model}"
        fit = fits[record.name.split("/")[-1].split("_")[0]]
        np.testing.assert_allclose(f(record.model.eval(wi, wo)), f(fit.brdf().eval(wi, wo)),
                                   rtol=1e-6, atol=1e-7)
    stand_in = {}
    for context, via in (("", "preview"), ("mtlx", "mtlx")):
        for record in loads[context].scene.materials:
            if record.name.endswith(f"_{via}_R"):
                stand_in[record.name] = record
    assert {r.source for r in stand_in.values()} == {"UsdPreviewSurface", "mtlx:open_pbr_surface"}
    scene = dataclasses.replace(exact, materials=tuple(stand_in.get(r.name, r)
                                                       for r in exact.materials))
    size = 32
    image = render(scene, RenderOptions(mode="direct", width=size, height=size, spp=16,
                                        progress=False)).image
    covered = pixel_regions(scene, trace.build(scene.geometry), size, size).materials
    for name, via in ROUND_TRIP_ROWS:
        left = covered[f"/Looks/{name}_{via}_L"]  # whole pixels only: no jitter at the edges
        right = covered[f"/Looks/{name}_{via}_R"]
        assert left.sum() >= 10 and (left == right[:, ::-1]).all()
        a, b = image[left].mean(axis=0), image[right].mean(axis=0)
        difference = np.abs(b - a) / a
        assert (difference <= ROUND_TRIP_BOUND[name, via]).all(), (name, via, difference)


# ---------------------------------------------------------------------------------------
# A metallic-workflow gold against Mitsuba's Au conductor (issue 16, item 0)
# ---------------------------------------------------------------------------------------

GOLD_STAGE = """
def Camera "cam"
{{
    float focalLength = 30
    float horizontalAperture = 20
    float verticalAperture = 20
    double3 xformOp:translate = (0, 2.8191, 1.0261)
    float3 xformOp:rotateXYZ = (-70, 0, 0)
    uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateXYZ"]
}}
def Material "Gold"
{{
    token outputs:surface.connect = </Gold/s.outputs:surface>
    token outputs:mitsuba:surface.connect = </Gold/au.outputs:surface>
    def Shader "s"
    {{
        uniform token info:id = "UsdPreviewSurface"
        color3f inputs:diffuseColor = ({r:.7f}, {g:.7f}, {b:.7f})
        float inputs:metallic = 1
        float inputs:roughness = 0.5477226
        token outputs:surface
    }}
    def Shader "au"
    {{
        uniform token info:id = "mitsuba:roughconductor"
        string inputs:material = "Au"
        string inputs:distribution = "ggx"
        float inputs:alpha = 0.3
        token outputs:surface
    }}
}}
def Mesh "Wall" (prepend apiSchemas = ["MaterialBindingAPI"])
{{
    int[] faceVertexCounts = [4]
    int[] faceVertexIndices = [0, 1, 2, 3]
    point3f[] points = [(-6, -6, 0), (6, -6, 0), (6, 6, 0), (-6, 6, 0)]
    uniform token subdivisionScheme = "none"
    rel material:binding = </Gold>
}}
def DistantLight "Sun"
{{
    float inputs:intensity = 10000
    float3 xformOp:rotateXYZ = (70, 0, 0)
    uniform token[] xformOpOrder = ["xformOp:rotateXYZ"]
}}
"""


def fresnel_ratio(scene, model_a, model_b, size: int, spp: int) -> np.ndarray:
    """Per channel, `Σ f_a cos θi / Σ f_b cos θi` over the camera samples that hit the wall
    (the plane z = 0, normal +z, lit by the scene's distant light): the ratio of the two
    models' renders of this scene under direct light."""
    import jax

    from renderer.trace.camera import generate_rays

    o, d, _, _ = generate_rays(scene.camera, size, size, jax.random.PRNGKey(0), spp=spp)
    o, d = f(o).reshape(-1, 3), f(d).reshape(-1, 3)
    t = -o[:, 2] / d[:, 2]
    p = o + t[:, None] * d
    hit = (t > 0) & (np.abs(p[:, 0]) < 6) & (np.abs(p[:, 1]) < 6)
    wo = -d[hit]
    wi = np.broadcast_to(f(scene.lights.distant.direction)[0], wo.shape)
    args = (wi.astype(np.float32), wo.astype(np.float32))
    return (f(model_a.eval(*args)) * wi[:, 2:]).sum(0) / (f(model_b.eval(*args)) * wi[:, 2:]).sum(0)


@pytest.mark.mitsuba
def test_gold_matches_mitsuba_au_within_the_fresnel_difference(tmp_path):
    """A UsdPreviewSurface gold (`metallic = 1`, `diffuseColor` = Au's normal reflectance, α 0.3)
    against Mitsuba's `roughconductor` Au (GGX, α 0.3), both rendered by Mitsuba (the
    `--reference` renderer) with the light and the camera mirrored at 70° from the normal.

    The two differ only in the Fresnel term (F0 = F90 = albedo against the conductor's
    curve). That difference is measured on its own, `fresnel_ratio`, and the Mitsuba renders
    must differ by it and by no more (two seeds bound the noise)."""
    import dataclasses

    from brdf.mitsuba.presets import conductor_preset
    from renderer.reference.scene import render_reference

    au = conductor_preset("Au")
    r, g, b = f(au.normal_reflectance())
    scene, _ = load_stage(write(tmp_path, GOLD_STAGE.format(r=r, g=g, b=b)))
    (gold,) = scene.materials
    assert gold.source == "UsdPreviewSurface" and gold.mitsuba["type"] == "roughconductor"
    exact_au = GGX(np.float32(0.3), fresnel=au)
    size, spp = 16, 16
    measured = fresnel_ratio(scene, gold.model, exact_au, size, spp)
    preview_scene = dataclasses.replace(scene, materials=(dataclasses.replace(gold, mitsuba=None),))
    ratios = []
    for seed in (0, 1):
        ours = render_reference(preview_scene, size, size, spp, seed=seed).image.mean(axis=(0, 1))
        truth = render_reference(scene, size, size, spp, seed=seed).image.mean(axis=(0, 1))
        ratios.append(ours / truth)
    observed, spread = np.mean(ratios, axis=0), np.abs(ratios[0] - ratios[1])
    tolerance = 0.01 + 3 * spread
    # The Fresnel curves differ visibly here (blue most: gold's conductor rises towards white).
    assert abs(measured[2] - 1) > 0.1, measured
    np.testing.assert_array_less(np.abs(observed - measured), tolerance)
    np.testing.assert_array_less(np.abs(observed - 1), np.abs(measured - 1) + tolerance)
    # The previous mapping, F0 = 0.04 · albedo, was 25 times too dark at normal incidence.
    assert (np.abs(observed - 1) < 0.5).all()


# ---------------------------------------------------------------------------------------
# The mappings against MaterialX's own evaluation of the node graphs
# ---------------------------------------------------------------------------------------

REFERENCE_CASES = {
    # (node, case): (inputs, documented ratio of our energy to MaterialX's, with and without
    # MaterialX's multiple-scattering compensation); docs/materials.md lists them.
    ("open_pbr_surface", "default plastic"): ({}, 1.116, 1.122),
    ("open_pbr_surface", "gold metal"): ({"base_metalness": 1.0, "base_color": (0.967, 0.802, 0.324),
                                          "specular_roughness": 0.55}, 0.858, 0.978),
    ("open_pbr_surface", "coated red"): ({"base_color": (0.6, 0.1, 0.1), "coat_weight": 1.0,
                                          "coat_roughness": 0.1}, 1.236, 1.237),
    ("standard_surface", "default"): ({}, 1.152, 1.156),
    ("standard_surface", "copper"): ({"metalness": 1.0, "base_color": (0.95, 0.64, 0.54),
                                      "specular_roughness": 0.3}, 0.957, 0.992),
    ("UsdPreviewSurface", "default"): ({}, 1.025, 1.035),
    ("UsdPreviewSurface", "gold metallic"): ({"metallic": 1.0, "diffuseColor": (0.967, 0.802, 0.324),
                                             "roughness": 0.55}, 0.866, 0.985),
}


@pytest.fixture(scope="module")
def reference_plan():
    from fitting import plans

    plan = plans.uniform(4096)
    return (jnp.asarray(plan.wi, jnp.float32), jnp.asarray(plan.wo, jnp.float32),
            jnp.asarray(plan.weight, jnp.float32))


def test_materialx_reference_port_pieces(reference_plan):
    """Where our lobes and MaterialX's closures are the same function, the port agrees: the
    OpenPBR metal without multiple-scattering compensation is `GGX` with the height-correlated
    Smith term and the F82 Fresnel; MaterialX's albedo fit is within 4 % of the integral."""
    from brdf.surfaces import materialx_reference as ref

    wi, wo, _ = reference_plan
    base, tint = (0.9, 0.6, 0.3), (0.8, 0.9, 1.0)
    response = ref.open_pbr_response({"base_metalness": 1.0, "base_color": base,
                                      "specular_color": tint, "specular_roughness": 0.5},
                                     wi, wo, energy_compensation=False)
    lobe = GGX(np.float32(0.25), fresnel=GeneralizedSchlick(np.array(base), 1.0, np.array(tint)),
               masking="height-correlated")
    ours = f(lobe.eval(wi, wo)) * f(wi)[:, 2:]
    np.testing.assert_allclose(f(response), ours, rtol=1e-4, atol=1e-7)
    for mu in (1.0, 0.5, 0.2):
        v = jnp.asarray([np.sqrt(1 - mu * mu), 0.0, mu], jnp.float32)
        for alpha in (0.1, 0.5):
            integral = float(GGX(np.float32(alpha), masking="height-correlated")
                             .directional_albedo(v, 96)[0])
            fit = float(ref.dir_albedo(jnp.asarray([mu]), alpha, 1.0, 1.0)[0, 0])
            assert fit == pytest.approx(integral, rel=0.04), (mu, alpha)
    with pytest.raises(ValueError, match="transmission_weight"):
        ref.open_pbr_response({"transmission_weight": 0.5}, wi, wo)


@pytest.mark.parametrize("case", list(REFERENCE_CASES))
def test_mapping_against_materialx_reference(case, reference_plan):
    """Our summed lobes against MaterialX's layered, energy-compensated graph: the ratio of
    the reflected energy over a uniform plan of light and view directions is the documented
    one (the mapping's cost, measured), and the `log` loss between the two stays small."""
    from brdf.surfaces import materialx_reference as ref

    node, _ = case
    inputs, with_compensation, without = REFERENCE_CASES[case]
    wi, wo, weight = reference_plan
    ours = f(SHADING_MODELS[node].to_brdf(inputs).model.eval(wi, wo)) * f(wi)[:, 2:]
    for compensate, documented in ((True, with_compensation), (False, without)):
        theirs = f(ref.RESPONSES[node](inputs, wi, wo, energy_compensation=compensate))
        ratio = float((f(weight)[:, None] * ours).sum() / (f(weight)[:, None] * theirs).sum())
        assert ratio == pytest.approx(documented, abs=0.005), (case, compensate, ratio)
        log = float((f(weight)[:, None] * (np.log1p(ours) - np.log1p(theirs)) ** 2).sum()
                    / (3 * f(weight).sum()))
        assert log < 2e-3, (case, compensate, log)


def test_a_failed_fit_keeps_its_exact_shader_only(tmp_path):
    from pxr import Usd, UsdShade

    from fitting.usd_export import write_material_layer

    failed = fit_result("ggx", {"alpha": float("nan"), "f0": [0.5, 0.5, 0.5]})
    path = write_material_layer({"failed": failed}, tmp_path / "fitted.usda")
    stage = Usd.Stage.Open(str(path))
    material = UsdShade.Material(stage.GetPrimAtPath("/Materials/failed"))
    assert material.GetSurfaceOutput("brdf").HasConnectedSource()
    assert not material.GetSurfaceOutput().HasConnectedSource()
    assert not material.GetSurfaceOutput("mtlx")  # not authored
    error = material.GetPrim().GetCustomData()["brdf"]["approximations"]["error"]
    assert "alpha" in error


RED_ROUGHNESS = INVALID.replace('name="no_such_input" type="float" value="1"',
                                'name="specular_roughness" type="float" value="red"')
"""`INVALID`'s document with a float input of value `red`."""


def test_a_materialx_value_of_the_wrong_type_is_named_and_the_stage_loads(tmp_path):
    """`value="red"` on a float input: the input is left at its default, a warning names the
    document and the input, and the rest of the material (and the stage) loads."""
    (tmp_path / "red.mtlx").write_text(RED_ROUGHNESS)
    stage = write(tmp_path, '''
def Material "Red" (references = @./red.mtlx@</MaterialX/Materials/M_odd>) {}
def Mesh "t" (prepend apiSchemas = ["MaterialBindingAPI"])
{
    int[] faceVertexCounts = [3]
    int[] faceVertexIndices = [0, 1, 2]
    point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    rel material:binding = </Red>
}
''')
    scene, warnings = load_stage(stage)
    (red,) = [r for r in scene.materials if r.name == "/Red"]
    assert red.source == "mtlx:open_pbr_surface"
    assert any(str(tmp_path / "red.mtlx") in w and "SR_odd/specular_roughness" in w
               and "'red' is not a float value" in w for w in warnings), warnings
    with pytest.raises(ValueError, match="'red' is not a float value"):
        mtlx.parse_value("float", "red")
    with pytest.raises(ValueError, match="'0.1, x' is not a color3 value"):
        mtlx.parse_value("color3", "0.1, x")
