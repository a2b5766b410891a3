"""The scene spec: one TOML file describes one scene (object, material, boundary, light, camera).

Strict by design: frozen pydantic models with extra="forbid", so that a typo is
an error naming the file and the key path. Units are in field names. Renderer settings do not
belong here: they live in TSM variants and reference budgets.

Example::

    [object]
    primitive = "sphere"
    size_mm = 10.0

    [material]
    preset = "Marble"

    [light]
    direction = [-1.0, -1.0, 0.0]   # direction the light travels

    [camera]
    origin_mm = [0.0, 0.0, 40.0]
    target_mm = [0.0, 0.0, 0.0]
    fov_deg = 25.0
    resolution = [128, 128]
"""
from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Literal, Optional, Union

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from harness.core import names
from harness.core.errors import SpecError
from harness.physics import materials as materials_mod
from harness.scene import mesh_search

PRIMITIVES = ("sphere", "box", "torus", "u_block", "bowl")
Vec3 = tuple[float, float, float]
# Every number in a spec must be finite and at most this large in magnitude (mm, 1/mm, W/m^2...):
# beyond it float32 renderers overflow or lose every significant digit.
MAX_MAGNITUDE = 1e9
# The renderers compute in float32. A positive coefficient below COEFF_MIN_PER_MM (after density)
# or an irradiance channel below IRRADIANCE_MIN would reach float32's denormals in the transport's
# products (1e-300 is 0 in float32: an albedo of 0); radiance is linear in irradiance, so nothing
# is lost by using larger values. FLOAT32_SPAN: the largest distance from the origin, in object
# sizes, at which float32 still resolves a thousandth of the object (its ulp is 1.2e-7 of the value).
COEFF_MIN_PER_MM = 1e-20
IRRADIANCE_MIN = 1e-12
FLOAT32_SPAN = 1e4
# The diffuse-Fresnel fit F_dr (Egan & Hilgeman, used by Jensen's dipole) leaves [0, 1] above
# eta ~ 3.9, where A and the dipole turn negative; the spec accepts what the model covers.
ETA_MAX = 3.0


def _tuplify(v):
    if isinstance(v, list):
        return tuple(_tuplify(x) for x in v)
    return v


def _check_finite(v, what="value"):
    if isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool)):
        if not math.isfinite(v):
            raise ValueError(f"must be finite, got {v}")
        if abs(v) > MAX_MAGNITUDE:
            raise ValueError(f"{v:g} is out of range (|x| <= {MAX_MAGNITUDE:g})")
    elif isinstance(v, tuple):
        for x in v:
            _check_finite(x, what)
    return v


class _Strict(BaseModel):
    """Frozen, unknown keys forbidden, strict types (no "32" for 32, no true for 1), every number
    finite and of sane magnitude. TOML arrays are read as tuples."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    @model_validator(mode="before")
    @classmethod
    def _arrays_as_tuples(cls, data):
        if isinstance(data, dict):
            return {k: _tuplify(v) for k, v in data.items()}
        return data

    @field_validator("*", mode="after")
    @classmethod
    def _finite(cls, v):
        return _check_finite(v, "a number")


class ObjectSpec(_Strict):
    """The translucent object: a mesh file or a procedural primitive, sized in mm and posed."""

    mesh: Optional[str] = Field(None, description="Mesh file (OBJ/PLY/STL), found on the mesh search path")
    primitive: Optional[Literal["sphere", "box", "torus", "u_block", "bowl"]] = Field(
        None, description="Procedural solid; u_block and bowl are deliberately concave")
    size_mm: Union[float, Vec3] = Field(
        10.0, description="Extent in mm: one number scales the largest extent (sphere: diameter); "
                          "three give per-axis extents (box, u_block)")
    position_mm: Vec3 = (0.0, 0.0, 0.0)
    rotation_deg: Vec3 = Field((0.0, 0.0, 0.0), description="Euler angles about x, then y, then z")
    tube_ratio: float = Field(0.3, gt=0.0, lt=0.5, description="torus: tube radius / outer diameter")

    @model_validator(mode="after")
    def _one_source(self):
        if (self.mesh is None) == (self.primitive is None):
            raise ValueError("give exactly one of `mesh` (a file) or `primitive` "
                             f"(one of {', '.join(PRIMITIVES)})")
        sizes = self.size_mm if isinstance(self.size_mm, tuple) else (self.size_mm,)
        if any(not (s > 0 and math.isfinite(s)) for s in sizes):
            raise ValueError("size_mm must be positive and finite")
        return self


class MaterialSpec(_Strict):
    """A Jensen 2001 preset by name, or explicit coefficients (1/mm, RGB) and eta."""

    preset: Optional[str] = None
    sigma_s_prime_per_mm: Optional[Vec3] = None
    sigma_a_per_mm: Optional[Vec3] = None
    eta: Optional[float] = Field(None, ge=1.0, le=ETA_MAX,
                                 description=f"relative index of refraction, 1..{ETA_MAX:g} (the dipole's "
                                             "diffuse-Fresnel fit is not valid beyond)")
    density: float = Field(1.0, gt=0.0, le=1e6, description="multiplies both coefficients (paper Figs. 8, 9)")

    @field_validator("preset")
    @classmethod
    def _known(cls, v):
        return materials_mod.check_name(v) if v is not None else v

    @field_validator("sigma_s_prime_per_mm")
    @classmethod
    def _positive(cls, v):
        if v is not None and any(not (x > 0 and math.isfinite(x)) for x in v):
            raise ValueError("reduced scattering must be > 0 in every channel (1/mm): at albedo 0 no light "
                             "scatters below the surface, so every renderer's image is black and there is "
                             "nothing to compare; for the absorbing limit use a small positive value, e.g. "
                             "1e-3 x sigma_a_per_mm")
        return v

    @field_validator("sigma_a_per_mm")
    @classmethod
    def _nonneg(cls, v):
        if v is not None and any(not (x >= 0 and math.isfinite(x)) for x in v):
            raise ValueError("absorption must be >= 0 in every channel (1/mm)")
        return v

    @model_validator(mode="after")
    def _complete(self):
        explicit = (self.sigma_s_prime_per_mm, self.sigma_a_per_mm)
        if self.preset is None and any(v is None for v in explicit):
            raise ValueError("give `preset` (a Jensen 2001 name, see `tsmh materials`) or both "
                             "`sigma_s_prime_per_mm` and `sigma_a_per_mm`")
        return self

    def resolve(self) -> materials_mod.Material:
        """The medium this spec describes, density applied."""
        base = materials_mod.preset(self.preset) if self.preset else None
        ss = self.sigma_s_prime_per_mm or base.sigma_s_prime_per_mm
        sa = self.sigma_a_per_mm or base.sigma_a_per_mm
        eta = self.eta if self.eta is not None else (base.eta if base else 1.3)
        name = base.name if base and not (self.sigma_s_prime_per_mm or self.sigma_a_per_mm) else "custom"
        mat = materials_mod.Material(name, tuple(ss), tuple(sa), float(eta)).scaled(self.density)
        if max(mat.sigma_s_prime_per_mm) + max(mat.sigma_a_per_mm) > 1e6:
            raise ValueError("sigma_s' + sigma_a times density exceeds 1e6 per mm (a mean free path below "
                             "1 nm): lower `density` or the coefficients")
        tiny = [f"{k}[{i}] = {x:g}" for k, v in (("sigma_s_prime_per_mm", mat.sigma_s_prime_per_mm),
                                                 ("sigma_a_per_mm", mat.sigma_a_per_mm))
                for i, x in enumerate(v) if 0 < x < COEFF_MIN_PER_MM]
        if tiny:
            raise ValueError(f"{', '.join(tiny)} (times density) is below {COEFF_MIN_PER_MM:g} per mm, which the "
                             "renderers' float32 arithmetic cannot carry (1e-300 is 0 in float32, an albedo of 0): "
                             f"use 0 for no absorption, or at least {COEFF_MIN_PER_MM:g}")
        return mat

    @model_validator(mode="after")
    def _resolvable(self):
        if self.preset is not None or (self.sigma_s_prime_per_mm and self.sigma_a_per_mm):
            self.resolve()
        return self


class BoundarySpec(_Strict):
    """The optical boundary of the object.

    - `index_matched`: eta = 1 on both sides of the comparison (isolates the interior model);
    - `smooth_dielectric`: a smooth interface at the material's own eta (Jensen's measured
      regime); the path tracer uses the refracted next-event-estimation integrator;
    - `rough_dielectric`: a GGX-rough interface of the given roughness (slow, and its roughness
      changes the answer: measured, not assumed)."""

    kind: Literal["index_matched", "smooth_dielectric", "rough_dielectric"] = "index_matched"
    roughness: Optional[float] = Field(None, gt=0.0, le=1.0, description="GGX alpha (rough_dielectric)")

    @field_validator("kind", mode="before")
    @classmethod
    def _aliases(cls, v):
        if isinstance(v, str) and v in ("dielectric", "smooth"):
            raise ValueError(f"unknown boundary kind {v!r}: did you mean \"smooth_dielectric\"?")
        return v

    @model_validator(mode="after")
    def _rough(self):
        if self.kind == "rough_dielectric" and self.roughness is None:
            raise ValueError("rough_dielectric needs `roughness` (GGX alpha in (0, 1]); for a smooth "
                             "interface use kind = \"smooth_dielectric\"")
        if self.kind != "rough_dielectric" and self.roughness is not None:
            raise ValueError("`roughness` applies only to kind = \"rough_dielectric\"")
        return self


def light_direction(azimuth_deg: float, elevation_deg: float) -> tuple[float, float, float]:
    """The travel direction of a light that comes from azimuth `azimuth_deg` (about +y, from +z
    towards +x) and elevation `elevation_deg` (above the x-z plane; 90 = from straight above)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    frm = (math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a))
    return tuple(-x for x in frm)


class LightSpec(_Strict):
    """One parallel (directional) light, as in the paper. Give `direction` (the way it travels),
    or `azimuth_deg` and `elevation_deg` (where it comes from: azimuth about +y from +z towards
    +x, elevation above the x-z plane), which are turned into `direction` on load (so a spec
    means one light however it was written, and hashes alike)."""

    direction: Vec3 = Field((-1.0, -1.0, 0.0), description="direction the light travels (normalised on load)")
    irradiance: Vec3 = Field((1.0, 1.0, 1.0), description="irradiance normal to the beam, RGB")

    @model_validator(mode="before")
    @classmethod
    def _from_angles(cls, data):
        if not isinstance(data, dict) or not ({"azimuth_deg", "elevation_deg"} & set(data)):
            return data
        d = dict(data)
        if "direction" in d:
            raise ValueError("give `direction`, or `azimuth_deg` and `elevation_deg`, not both")
        az, el = d.pop("azimuth_deg", None), d.pop("elevation_deg", None)
        for name, v in (("azimuth_deg", az), ("elevation_deg", el)):
            if v is None:
                raise ValueError(f"`{name}` is missing: give both azimuth_deg and elevation_deg")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"`{name}` must be a finite number of degrees (got {v!r})")
        if not -90.0 <= el <= 90.0:
            raise ValueError(f"elevation_deg {el} must lie in [-90, 90]")
        d["direction"] = light_direction(float(az), float(el))
        return d

    @field_validator("direction")
    @classmethod
    def _nonzero(cls, v):
        n = math.sqrt(sum(x * x for x in v))
        if not (n > 1e-9 and math.isfinite(n)):
            raise ValueError("light direction must be a non-zero finite vector (it points nowhere)")
        return tuple(x / n for x in v)

    @field_validator("irradiance")
    @classmethod
    def _nonneg(cls, v):
        if any(not (x >= 0 and math.isfinite(x)) for x in v) or max(v) <= 0:
            raise ValueError("irradiance must be >= 0 per channel and not all zero")
        tiny = [f"{x:g}" for x in v if 0 < x < IRRADIANCE_MIN]
        if tiny:
            raise ValueError(f"{', '.join(tiny)} is below {IRRADIANCE_MIN:g}: the renderers' float32 transport would "
                             "underflow to black; radiance is linear in irradiance, so use 0 or a value near 1 and "
                             "scale the images")
        return v


class CameraSpec(_Strict):
    """Pinhole look-at camera; vertical field of view; image row 0 at the top."""

    origin_mm: Vec3 = (0.0, 0.0, 40.0)
    target_mm: Vec3 = (0.0, 0.0, 0.0)
    up: Vec3 = (0.0, 1.0, 0.0)
    fov_deg: float = Field(30.0, gt=0.0, lt=180.0)

    @field_validator("up")
    @classmethod
    def _up(cls, v):
        if math.sqrt(sum(x * x for x in v)) < 1e-9:
            raise ValueError("camera `up` must be a non-zero vector")
        return v
    resolution: tuple[int, int] = Field((128, 128), description="width, height in pixels")

    @field_validator("resolution")
    @classmethod
    def _res(cls, v):
        if v[0] < 1 or v[1] < 1 or v[0] > 8192 or v[1] > 8192:
            raise ValueError("resolution must be two integers in [1, 8192] (width, height)")
        return v

    @model_validator(mode="after")
    def _frame(self):
        f = [t - o for t, o in zip(self.target_mm, self.origin_mm)]
        fl = math.sqrt(sum(x * x for x in f))
        if fl < 1e-9:
            raise ValueError("camera target_mm must differ from origin_mm")
        c = [f[1] * self.up[2] - f[2] * self.up[1], f[2] * self.up[0] - f[0] * self.up[2],
             f[0] * self.up[1] - f[1] * self.up[0]]
        if math.sqrt(sum(x * x for x in c)) < 1e-9 * fl:
            raise ValueError("camera `up` must not be parallel to the viewing direction")
        return self


class Scene(_Strict):
    """A whole scene. `source_dir` is where relative mesh paths are first looked up."""

    object: ObjectSpec
    material: MaterialSpec = MaterialSpec(preset="Marble")
    boundary: BoundarySpec = BoundarySpec()
    light: LightSpec = LightSpec()
    camera: CameraSpec = CameraSpec()
    name: str = "scene"
    _source_dir: Optional[Path] = PrivateAttr(None)
    _source_file: Optional[Path] = PrivateAttr(None)

    @field_validator("name")
    @classmethod
    def _file_safe_name(cls, v):
        if names.problem(v):
            raise ValueError(names.problem(v) + " (the scene's name, default the file's stem, names its outputs)")
        return v

    @model_validator(mode="after")
    def _float32_resolves_the_object(self):
        sizes = self.object.size_mm if isinstance(self.object.size_mm, tuple) else (self.object.size_mm,)
        size = max(sizes)
        for key, v in (("object.position_mm", self.object.position_mm), ("camera.origin_mm", self.camera.origin_mm),
                       ("camera.target_mm", self.camera.target_mm)):
            far = max(abs(x) for x in v)
            if far > FLOAT32_SPAN * size:
                raise ValueError(f"{key} = {list(v)} lies {far / size:.3g} object sizes from the origin; beyond "
                                 f"{FLOAT32_SPAN:g} the renderers' float32 positions cannot resolve the {size:g} mm "
                                 "object (their spacing there exceeds a thousandth of it): move the scene near the "
                                 "origin (only relative positions matter)")
        return self

    @model_validator(mode="after")
    def _rough_needs_an_interface(self):
        # compared in float32, the renderers' precision: an eta of 1 + 2e-16 is 1 to Mitsuba and the
        # GPU (found by the property test: Mitsuba refused such a rough interface at load time)
        if self.boundary.kind == "rough_dielectric" and abs(self.medium.eta - 1.0) < 1e-6:
            raise ValueError(f"boundary.kind: a rough_dielectric at eta = {self.medium.eta!r} is no interface (eta "
                             "must differ from 1 by at least 1e-6 for anything to refract or reflect); use kind = "
                             "\"index_matched\", or give the material an eta > 1")
        return self

    @property
    def source_dir(self) -> Path | None:
        """The folder of the file this scene was loaded from (None for a scene built in code)."""
        return self._source_dir

    def mark_source(self, path: str | Path) -> None:
        """Record the file this scene was read from (or written to): error messages name it and
        relative mesh paths are looked up beside it."""
        self._source_dir = Path(path).parent.resolve()
        self._source_file = Path(path)

    @property
    def source_file(self) -> str:
        """The file this scene was loaded from, or `<scene NAME>` for one built in code."""
        return str(self._source_file) if self._source_file is not None else f"<scene {self.name}>"

    @property
    def medium(self) -> materials_mod.Material:
        return self.material.resolve()

    @property
    def eta_effective(self) -> float:
        """The eta both renderers use: 1 for an index-matched boundary, else the material's."""
        return 1.0 if self.boundary.kind == "index_matched" else self.medium.eta

    def with_material(self, name: str) -> "Scene":
        """The same scene with a Jensen preset substituted (the scene's density kept).
        Raises SpecError naming `material.preset` for an unknown name."""
        try:
            mat = MaterialSpec(preset=name, density=self.material.density)
        except ValidationError as e:
            raise SpecError(f"--material {name}", [("material.preset", e.errors()[0]["msg"].removeprefix("Value error, "))]) from None
        return self.model_copy(update={"material": mat})

    def with_resolution(self, width: int, height: int | None = None) -> "Scene":
        """The same scene rendered at width x height pixels (height: width when None)."""
        res = (int(width), int(height if height is not None else width))
        return self.model_copy(update={"camera": self.camera.model_copy(update={"resolution": res})})

    def resolved_dict(self) -> dict:
        """Everything that determines an image, with defaults and the material resolved."""
        d = self.model_dump(mode="json")
        m = self.medium
        d["material"] = {"name": m.name, "sigma_s_prime_per_mm": list(m.sigma_s_prime_per_mm),
                         "sigma_a_per_mm": list(m.sigma_a_per_mm), "eta": m.eta,
                         "eta_effective": self.eta_effective}
        d.pop("name", None)
        return d


def source_dir(scene: Scene) -> Path | None:
    """Kept for callers of the function form: `scene.source_dir`."""
    return scene.source_dir


def source_file(scene: Scene) -> str:
    """Kept for callers of the function form: `scene.source_file`."""
    return scene.source_file


def _loc(loc) -> str:
    def field_part(p) -> bool:
        t = str(p)
        return not (t.startswith(("function-", "tagged")) or "[" in t or t in ("float", "int", "str", "bool", "tuple"))
    return ".".join(str(p) for p in loc if field_part(p))


def problems_of(e: ValidationError, prefix: str = "", unknown_key: str | None = None) -> list[tuple[str, str]]:
    """(key path, message) per pydantic error, the one translation of validation errors into what
    SpecError reports (scenes, suites, variant files): the key named with `prefix` (e.g.
    "variant."), an unknown key said with `unknown_key`, the offending input shown unless it is a
    table, and a cross-field rule's message naming its own key."""
    import re

    problems = []
    for err in e.errors():
        key = _loc(err["loc"])
        msg = err["msg"].removeprefix("Value error, ")
        if err["type"] == "extra_forbidden":
            msg = unknown_key or "unknown key (check spelling; `tsmh scene schema` lists the valid keys)"
        elif err["type"] != "value_error" and "input" in err and not isinstance(err["input"], dict):
            msg += f" (got {err['input']!r})"
        m = re.match(r"^([a-z_]+(?:\.[a-z_]+)+): (.*)$", msg, re.S)
        if m and not key:   # a cross-field rule names its own key
            key, msg = m.group(1), m.group(2)
        key = (prefix + key) if key else (prefix.rstrip(".") or "(top level)")
        if (key, msg) not in problems:
            problems.append((key, msg))
    return problems


def validate(model, data: dict, path: str | Path, prefix: str = "", unknown_key: str | None = None):
    """`model.model_validate(data)`, the one place a pydantic error becomes a SpecError naming
    `path` and every bad key (scenes, suites, variant files; see `problems_of`)."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise SpecError(path, problems_of(e, prefix, unknown_key)) from None


def parse(data: dict, path: str | Path = "<scene>") -> Scene:
    """Validate a dict; raise SpecError naming every bad key."""
    return validate(Scene, data, path)


def read_toml(path: Path, what: str, missing: str | None = None) -> dict:
    """The TOML file's table, or SpecError naming the file: missing, a folder, not UTF-8 text,
    unreadable, or not TOML. `what` ("a scene spec", "a suite", ...) goes into the messages."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SpecError(path, [("(file)", missing or f"no such file ({what} was expected)")]) from None
    except IsADirectoryError:
        raise SpecError(path, [("(file)", f"is a directory; give {what} file (.toml)")]) from None
    except UnicodeDecodeError:
        raise SpecError(path, [("(file)", f"is not a text file (not UTF-8); {what} is TOML text")]) from None
    except OSError as e:
        raise SpecError(path, [("(file)", f"cannot be read: {e.strerror or e}")]) from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(path, [("(toml)", str(e))]) from None


def load(path: str | Path, *, check_mesh: bool = True) -> Scene:
    """Load and validate a scene TOML file. Raises SpecError (exit code 2 in the CLI)."""
    path = Path(path)
    data = read_toml(path, "a scene spec", missing="no such file")
    data.setdefault("name", path.stem)
    scene = parse(data, path)
    scene.mark_source(path)
    if check_mesh and scene.object.mesh:
        try:
            mesh_search.find_mesh(scene.object.mesh, path.parent)
        except FileNotFoundError as e:
            raise SpecError(path, [("object.mesh", str(e))]) from None
    return scene


def dump(scene: Scene) -> str:
    """TOML text for a scene (only the fields that were set or differ from defaults)."""
    import tomli_w

    d = scene.model_dump(mode="json", exclude_none=True, exclude_defaults=True)
    d.pop("name", None)
    d.setdefault("object", scene.object.model_dump(mode="json", exclude_none=True))
    return tomli_w.dumps(d)


def json_schema() -> dict:
    return Scene.model_json_schema()
