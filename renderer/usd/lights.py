"""UsdLux lights as the light tables of `renderer.scene`, with the clarified UsdLux radiometry.

**Emission.** `L = intensity · 2^exposure · color · blackbody(colorTemperature)` (the last
factor only when `enableColorTemperature`; see `renderer.usd.blackbody`), then divided by the
light's size factor when `normalize` is on:

| light | table | size factor (normalize) | notes |
| --- | --- | --- | --- |
| `SphereLight` | `sphere` | world area `4π r²` | `r` = radius × the transform's mean scale (non-uniform scale warned) |
| `SphereLight` with `treatAsPoint` or radius 0 | `point` | — | radiant intensity `L π r²` (the sphere's far field), `L / 4` when normalized (the same power for any `r`), `L` for radius 0 unnormalized |
| `RectLight` | `rect` | world area `4 |half_u × half_v|` | a `texture:file` is ignored (warned) |
| `DiskLight` | `disk` | world area `π |half_u × half_v|` | |
| `CylinderLight` | `cylinder` | world side area `2π r · length` | `treatAsLine` is ignored: the cylinder is rendered |
| `DistantLight` | `distant` | `1` for angle 0, `π sin²θ` for `θ <= π/2`, `(2 - sin²θ) π` beyond, `θ = clamp(angle/2, 0, π)` | the angle is clipped to `[0, 360)` degrees |
| `DomeLight`, `DomeLight_1` | `dome` | ignored | a latlong OpenEXR `texture:file` multiplies `L`; other formats are warned and rendered white; a second dome is warned and dropped |

Areas are world-space, in m² (the world frame of `renderer.scene`); a normalized light of
zero area emits nothing (warned). A light whose emission comes out negative or not finite in
float32 (a negative `intensity` or `color`, a NaN, an `exposure` or intensity beyond float32's
range) has no physical meaning and would render negative or NaN pixels: it is dropped, and the
warning names its prim path, the inputs and the value they gave. So is a dome texture with a
negative or non-finite texel (the dome is then rendered untextured). Every input is read
with `usd_util.get_input`, so both `inputs:intensity` and the older bare `intensity` work.

**Shaping** (`ShapingAPI`): `shaping:cone:angle` (degrees, clipped to [0, 180]),
`shaping:cone:softness` (clipped to [0, 1]), `shaping:focus` (negative values are ignored, as
the text says) and `shaping:focusTint` go into `Shaping`; an IES profile
(`shaping:ies:file`) is not supported and is warned. Light filters and the
`MeshLightAPI`/`VolumeLightAPI`, `PortalLight`, `GeometryLight` and `PluginLight` are
unsupported and warned.

**Default light.** A stage without lights (look-development assets usually have none) is lit
as usdview lights it, by one light that `add_default` puts in the tables, so that every mode
and the Mitsuba reference render the same light (`DEFAULT_LIGHTS`):

- `distant` (the default): a delta `distant` light from the camera's direction (the camera's
  backward axis, usdview's camera light) of irradiance `π` W·m⁻², so that a white Lambertian
  surface facing the camera has radiance 1, as under usdview's headlight;
- `dome`: a uniform white `dome` of radiance 1 (usdview's default dome light), under which
  an unoccluded white Lambertian surface has radiance 1 too.

Its name in `Scene.light_names` is `DEFAULT_LIGHT_NAMES[kind]`, which is no prim path.
"""

from __future__ import annotations

import dataclasses
import math
import os

import numpy as np
from pxr import Sdf, Usd

from common.exr import read_exr
from renderer.scene import (
    LIGHT_TYPES,
    Camera,
    CylinderLights,
    DistantLights,
    DomeLights,
    Lights,
    MeshLights,
    PointLights,
    QuadLights,
    Shaping,
    SphereLights,
)
from renderer.usd.blackbody import blackbody_rgb
from renderer.usd.opengl import light_overrides
from renderer.usd.util import WarningLog, get_input, transform_normals, world_matrix

TYPES = (
    "SphereLight",
    "RectLight",
    "DiskLight",
    "CylinderLight",
    "DistantLight",
    "DomeLight",
    "DomeLight_1",
)
UNSUPPORTED = ("PortalLight", "GeometryLight", "PluginLight")
DEFAULT_LIGHTS = ("distant", "dome")
DEFAULT_LIGHT_NAMES = {"distant": "default distant light", "dome": "default dome light"}
DEFAULT_IRRADIANCE = math.pi
"""Irradiance of the default distant light, W·m⁻² (the module docstring)."""
_Y_TO_Z = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


_EMISSION_FIELDS = ("intensity", "radiance", "irradiance")
"""The row fields that carry a light's emission (one per table)."""


@dataclasses.dataclass
class _Common:
    path: str
    matrix: np.ndarray
    emission: np.ndarray
    normalize: bool
    diffuse: float
    specular: float
    shaping: tuple
    inputs: str  # the authored emission inputs, for messages


def _triple(values) -> str:
    """`(a, b, c)` of a colour, each with `%g`."""
    return "(" + ", ".join(f"{float(v):g}" for v in np.ravel(values)) + ")"


class LightCollector:
    """Reads light prims one by one (`add`) and builds the `Lights` tables (`tables`).

    **Arguments:**

    - `time`: the time code to read at.
    - `conversion`: the stage-to-world matrix (`usd_util.stage_conversion`).
    - `up_axis`: the stage's up axis (for `DomeLight_1`'s `poleAxis = "scene"`).
    - `log`: the warning list.
    """

    def __init__(self, time: Usd.TimeCode, conversion: np.ndarray, up_axis: str, log: WarningLog):
        self.time, self.conversion, self.up_axis, self.log = time, conversion, up_axis, log
        self.rows: dict[str, list[dict]] = {kind: [] for kind in LIGHT_TYPES if kind != "mesh"}

    # -- reading ---------------------------------------------------------------------------
    def _input(self, prim, name, default):
        return get_input(prim, name, self.time, default)

    def _float(self, prim, name, default: float) -> float:
        return float(self._input(prim, name, default))

    def _asset(self, prim, name) -> Sdf.AssetPath | None:
        """The asset-path input `name`, or None when it is not set or empty."""
        asset = self._input(prim, name, None)
        return asset if isinstance(asset, Sdf.AssetPath) and asset.path else None

    def _common(self, prim) -> _Common:
        intensity = self._float(prim, "intensity", 1.0)
        exposure = self._float(prim, "exposure", 0.0)
        color = np.asarray(self._input(prim, "color", (1.0, 1.0, 1.0)), dtype=np.float64)
        with np.errstate(over="ignore", invalid="ignore"):
            rgb = intensity * np.float64(2.0) ** exposure * color
        inputs = f"intensity {intensity:g}, exposure {exposure:g}, color {_triple(color)}"
        if bool(self._input(prim, "enableColorTemperature", False)):
            kelvin = self._float(prim, "colorTemperature", 6500.0)
            if kelvin > 0:
                rgb = rgb * blackbody_rgb(kelvin)
            else:
                self.log.add("non-positive colorTemperature ignored", prim.GetPath())
        filters = prim.GetRelationship("light:filters")
        if filters and filters.GetTargets():
            self.log.add("light filters are not supported", prim.GetPath())
        return _Common(
            path=str(prim.GetPath()),
            matrix=world_matrix(prim, self.time, self.conversion),
            emission=rgb,
            normalize=bool(self._input(prim, "normalize", False)),
            diffuse=self._float(prim, "diffuse", 1.0),
            specular=self._float(prim, "specular", 1.0),
            shaping=self._shaping(prim),
            inputs=inputs,
        )

    def _shaping(self, prim):
        angle = self._float(prim, "shaping:cone:angle", 180.0)
        softness = self._float(prim, "shaping:cone:softness", 0.0)
        focus = self._float(prim, "shaping:focus", 0.0)
        tint = np.asarray(self._input(prim, "shaping:focusTint", (0.0, 0.0, 0.0)), float)
        if self._asset(prim, "shaping:ies:file"):
            self.log.add("IES light profiles are not supported (ignored)", prim.GetPath())
        if focus < 0:
            focus = 0.0
        return (
            math.radians(min(max(angle, 0.0), 180.0)),
            min(max(softness, 0.0), 1.0),
            focus,
            tint,
        )

    def add(self, prim: Usd.Prim) -> None:
        """Read one light prim (a type of `TYPES`) into the tables."""
        kind = prim.GetTypeName()
        common = self._common(prim)
        if kind == "SphereLight":
            self._sphere(prim, common)
        elif kind in ("RectLight", "DiskLight"):
            self._planar(prim, common, kind)
        elif kind == "CylinderLight":
            self._cylinder(prim, common)
        elif kind == "DistantLight":
            self._distant(prim, common)
        else:
            self._dome(prim, common, kind)

    def _append(self, kind: str, prim, common: _Common, row: dict) -> None:
        """Add `row` to table `kind`, unless its emission is negative or not finite in float32
        (NaN, or beyond float32's range): such a light is dropped, warned with its prim path
        and the inputs that gave that value."""
        field = next(f for f in _EMISSION_FIELDS if f in row)
        with np.errstate(over="ignore", invalid="ignore"):
            value = np.asarray(row[field], np.float64)
            finite = np.all(np.isfinite(value.astype(np.float32)))
        if finite and np.all(value >= 0):
            self.rows[kind].append(dict(row, opengl=light_overrides(prim, self.time)))
            return
        reason = "not finite in float32" if not finite else "negative"
        self.log.add(f"light emission is {reason} ({common.inputs} give {field} "
                     f"{_triple(value)}); light dropped", prim.GetPath())

    # -- per type --------------------------------------------------------------------------
    @staticmethod
    def _row(common, **fields) -> dict:
        """A table row: `fields` and what every light type has (multipliers, prim path)."""
        return dict(fields, diffuse=common.diffuse, specular=common.specular, path=common.path)

    def _positioned(self, common, **fields) -> dict:
        """A row of a positioned type: also the emission axis, `to_world` and the shaping."""
        m = common.matrix
        axis = transform_normals(m, [(0.0, 0.0, -1.0)])[0]
        return self._row(common, axis=axis, to_world=m, shaping=common.shaping, **fields)

    def _area_radiance(self, prim, common, area: float) -> np.ndarray:
        """The radiance of an area light: the emission, divided by the world `area` when
        `normalize` is on (a normalized light of zero area emits nothing, warned)."""
        if not common.normalize:
            return common.emission
        if area <= 0:
            self.log.add("normalized light of zero area emits nothing", prim.GetPath())
            return 0.0 * common.emission
        return common.emission / area

    def _scales(self, prim, matrix, *axes):
        lengths = np.linalg.norm(matrix[:3, :3][:, list(axes)], axis=0)
        if lengths.max() > lengths.min() * (1 + 1e-4):
            self.log.add(
                "non-uniform scale on a round light is approximated by the mean scale",
                prim.GetPath(),
            )
        return float(lengths.mean())

    def _sphere(self, prim, common):
        radius = self._float(prim, "radius", 0.5) * self._scales(prim, common.matrix, 0, 1, 2)
        center = common.matrix[:3, 3]
        point = bool(self._input(prim, "treatAsPoint", False)) or radius <= 0
        if point:
            if common.normalize:
                intensity = common.emission / 4.0
            elif radius > 0:
                intensity = common.emission * math.pi * radius**2
            else:
                intensity = common.emission
            row = self._positioned(common, position=center, intensity=intensity)
            self._append("point", prim, common, row)
            return
        area = 4.0 * math.pi * radius**2
        self._append(
            "sphere", prim, common,
            self._positioned(
                common,
                center=center,
                radius=radius,
                radiance=self._area_radiance(prim, common, area),
                area=area,
            )
        )

    def _planar(self, prim, common, kind):
        m = common.matrix
        if kind == "RectLight":
            w = self._float(prim, "width", 1.0) / 2.0
            h = self._float(prim, "height", 1.0) / 2.0
            if self._asset(prim, "texture:file"):
                self.log.add("RectLight textures are not supported (ignored)", prim.GetPath())
        else:
            w = h = self._float(prim, "radius", 0.5)
        half_u = m[:3, :3] @ [w, 0.0, 0.0]
        half_v = m[:3, :3] @ [0.0, h, 0.0]
        cross = float(np.linalg.norm(np.cross(half_u, half_v)))
        area = 4.0 * cross if kind == "RectLight" else math.pi * cross
        row = self._positioned(
            common,
            center=m[:3, 3],
            half_u=half_u,
            half_v=half_v,
            radiance=self._area_radiance(prim, common, area),
            area=area,
        )
        row["normal"] = row.pop("axis")
        self._append("rect" if kind == "RectLight" else "disk", prim, common, row)

    def _cylinder(self, prim, common):
        m = common.matrix
        length = self._float(prim, "length", 1.0)
        radius = self._float(prim, "radius", 0.5) * self._scales(prim, m, 1, 2)
        half_axis = m[:3, :3] @ [length / 2.0, 0.0, 0.0]
        area = 2.0 * math.pi * radius * 2.0 * float(np.linalg.norm(half_axis))
        self._append(
            "cylinder", prim, common,
            self._positioned(
                common,
                center=m[:3, 3],
                half_axis=half_axis,
                radius=radius,
                radiance=self._area_radiance(prim, common, area),
                area=area,
            )
        )

    def _distant(self, prim, common):
        angle = self._float(prim, "angle", 0.53)
        angle = min(max(angle, 0.0), 360.0 - 1e-6)
        theta = min(max(math.radians(angle) / 2.0, 0.0), math.pi)
        if theta == 0:
            size = 1.0
        elif theta <= math.pi / 2:
            size = math.pi * math.sin(theta) ** 2
        else:
            size = (2.0 - math.sin(theta) ** 2) * math.pi
        radiance = common.emission / size if common.normalize else common.emission
        if theta == 0:
            irradiance = radiance
        else:
            irradiance = radiance * math.pi * math.sin(min(theta, math.pi / 2)) ** 2
        direction = common.matrix[:3, :3] @ [0.0, 0.0, 1.0]
        direction = direction / max(np.linalg.norm(direction), 1e-300)
        self._append(
            "distant", prim, common,
            self._row(
                common,
                direction=direction,
                half_angle=theta,
                radiance=radiance,
                irradiance=irradiance,
            )
        )

    def _dome(self, prim, common, kind):
        if self.rows["dome"]:
            self.log.add("only one DomeLight is supported; further domes dropped", prim.GetPath())
            return
        u, _, vt = np.linalg.svd(common.matrix[:3, :3])
        rotation = u @ vt
        if kind == "DomeLight_1":
            pole = str(self._input(prim, "poleAxis", "scene"))
            if pole == "Z" or (pole == "scene" and self.up_axis == "Z"):
                rotation = rotation @ _Y_TO_Z
        texture = self._dome_texture(prim)
        self._append("dome", prim, common, self._row(common, radiance=common.emission,
                                                     rotation=rotation, texture=texture))

    def _dome_texture(self, prim):
        asset = self._asset(prim, "texture:file")
        if asset is None:
            return None
        fmt = str(self._input(prim, "texture:format", "automatic"))
        if fmt not in ("automatic", "latlong"):
            self.log.add(
                f"DomeLight texture format {fmt!r} is not supported; dome rendered "
                "without its texture",
                prim.GetPath(),
            )
            return None
        path = asset.resolvedPath or asset.path
        if not os.path.isfile(path):
            self.log.add(
                f"DomeLight texture {asset.path!r} not found; dome rendered without its texture",
                prim.GetPath(),
            )
            return None
        try:
            image = read_exr(path).rgb
        except Exception as exc:  # noqa: BLE001 - any unreadable file is a warning
            self.log.add(
                f"DomeLight texture {asset.path!r} unreadable ({exc}); dome rendered "
                "without its texture",
                prim.GetPath(),
            )
            return None
        bad = ~np.isfinite(image) | (image < 0)
        if bad.any():
            self.log.add(
                f"DomeLight texture {asset.path!r} has {int(bad.any(axis=-1).sum())} negative "
                "or non-finite texels; dome rendered without its texture",
                prim.GetPath(),
            )
            return None
        if image.shape[1] != 2 * image.shape[0]:
            self.log.add(
                "DomeLight texture is not 2:1 (latlong expected); mapped as latlong anyway",
                prim.GetPath(),
            )
        return image

    def add_default(self, kind: str, camera: Camera) -> str:
        """Add the default light `kind` (one of `DEFAULT_LIGHTS`; the module docstring) for
        `camera`'s view, and return its name."""
        if kind not in DEFAULT_LIGHTS:
            raise ValueError(f"default light {kind!r} is not one of {DEFAULT_LIGHTS}")
        white = np.ones(3)
        row = dict(diffuse=1.0, specular=1.0, path=DEFAULT_LIGHT_NAMES[kind])
        if kind == "distant":
            backward = np.asarray(camera.to_world, np.float64)[:3, 2]
            row.update(direction=backward / np.linalg.norm(backward), half_angle=0.0,
                       radiance=DEFAULT_IRRADIANCE * white,
                       irradiance=DEFAULT_IRRADIANCE * white)
        else:
            row.update(radiance=white, rotation=np.eye(3), texture=None)
        self.rows[kind].append(row)
        return row["path"]

    # -- tables ----------------------------------------------------------------------------
    def names(self) -> dict[str, tuple[str, ...]]:
        return {kind: tuple(r["path"] for r in rows) for kind, rows in self.rows.items()}

    def opengl(self) -> dict[str, tuple[dict, ...]]:
        """Per light type, the OpenGL overrides of each row (`renderer.usd.opengl`; none for
        the default light)."""
        return {kind: tuple(r.get("opengl", {}) for r in rows) for kind, rows in self.rows.items()}

    def tables(self, mesh: MeshLights) -> Lights:
        """The `Lights` of everything added, with the emissive-triangle table `mesh`."""

        def col(kind, name, shape=()):
            rows = self.rows[kind]
            if not rows:
                return np.zeros((0, *shape))
            return np.stack([np.asarray(r[name], dtype=np.float64) for r in rows])

        def shaping(kind):
            rows = self.rows[kind]
            if not rows:
                return Shaping.none(0)
            angle, soft, focus, tint = zip(*(r["shaping"] for r in rows), strict=True)
            return Shaping(np.array(angle), np.array(soft), np.array(focus), np.stack(tint))

        def common(kind):
            return dict(
                diffuse=col(kind, "diffuse"),
                specular=col(kind, "specular"),
                to_world=col(kind, "to_world", (4, 4)),
                shaping=shaping(kind),
            )

        def quads(kind):
            return QuadLights(
                center=col(kind, "center", (3,)),
                half_u=col(kind, "half_u", (3,)),
                half_v=col(kind, "half_v", (3,)),
                normal=col(kind, "normal", (3,)),
                radiance=col(kind, "radiance", (3,)),
                area=col(kind, "area"),
                **common(kind),
            )

        dome_rows = self.rows["dome"]
        texture = dome_rows[0]["texture"] if dome_rows else None
        return Lights(
            point=PointLights(
                position=col("point", "position", (3,)),
                axis=col("point", "axis", (3,)),
                intensity=col("point", "intensity", (3,)),
                **common("point"),
            ),
            sphere=SphereLights(
                center=col("sphere", "center", (3,)),
                radius=col("sphere", "radius"),
                axis=col("sphere", "axis", (3,)),
                radiance=col("sphere", "radiance", (3,)),
                area=col("sphere", "area"),
                **common("sphere"),
            ),
            rect=quads("rect"),
            disk=quads("disk"),
            cylinder=CylinderLights(
                center=col("cylinder", "center", (3,)),
                half_axis=col("cylinder", "half_axis", (3,)),
                radius=col("cylinder", "radius"),
                axis=col("cylinder", "axis", (3,)),
                radiance=col("cylinder", "radiance", (3,)),
                area=col("cylinder", "area"),
                **common("cylinder"),
            ),
            distant=DistantLights(
                direction=col("distant", "direction", (3,)),
                half_angle=col("distant", "half_angle"),
                radiance=col("distant", "radiance", (3,)),
                irradiance=col("distant", "irradiance", (3,)),
                diffuse=col("distant", "diffuse"),
                specular=col("distant", "specular"),
            ),
            dome=DomeLights(
                radiance=col("dome", "radiance", (3,)),
                rotation=col("dome", "rotation", (3, 3)),
                texture=np.ones((1, 1, 3)) if texture is None else texture,
                diffuse=col("dome", "diffuse"),
                specular=col("dome", "specular"),
            ),
            mesh=mesh,
        )
