"""The parameter schema: JSON round trip, JSON Schema, bounds, reparameterisation, docs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import jsonschema
import numpy as np
import pytest
from conftest import fuzz_examples
from hypothesis import example, given, settings
from hypothesis import strategies as st

import atmos
from atmos._app._cli import main

README = Path(__file__).resolve().parent.parent / "README.md"
TABLE_START = "<!-- schema-table:start -->"
TABLE_END = "<!-- schema-table:end -->"

SETTINGS = settings(max_examples=fuzz_examples(60))  # deadline and health checks: the profile (conftest)


@pytest.fixture(scope="module")
def validator():
    return jsonschema.Draft202012Validator(atmos.json_schema())


def _bit_identical(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _accepted_by_check(p: atmos.Parameter, value) -> bool:
    try:
        p.check(value)
    except atmos.ParameterError:
        return False
    return True


# -- strategies ------------------------------------------------------------------------


def _valid_scalar(p: atmos.Parameter, max_value: float = 1e300):
    return st.floats(
        min_value=-max_value if p.lower is None else p.lower,
        max_value=max_value if p.upper is None else p.upper,
        exclude_min=p.lower is not None and p.lower_open,
        exclude_max=p.upper is not None and p.upper_open,
        allow_nan=False,
        allow_infinity=False,
    )


def _valid_value(p: atmos.Parameter):
    scalar = _valid_scalar(p)
    if p.shape == ():
        return scalar
    return st.one_of(scalar, st.lists(scalar, min_size=3, max_size=3))


@st.composite
def valid_atmosphere_dicts(draw):
    """Parameter objects that every check accepts, the cross-field rule included."""
    data = {}
    for p in atmos.PARAMETERS:
        if p.key == "atmosphere_radius" or draw(st.booleans()):
            data[p.key] = draw(_valid_value(p))
    planet = data.get("planet_radius", atmos.parameter("planet_radius").default)
    upper = atmos.parameter("atmosphere_radius").upper
    if planet >= upper:  # no atmosphere fits above the largest planet
        planet = data["planet_radius"] = upper / 2
    data["atmosphere_radius"] = draw(
        st.floats(min_value=planet, max_value=upper, exclude_min=True, allow_nan=False, allow_infinity=False)
    )
    return data


_json_scalars = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.booleans(),
    st.none(),
    st.text(max_size=3),
    st.sampled_from([0, 1, -1, 0.5, -0.5, 0.0, 1.0, -1.0, 5e-324, 1e308]),
)
_json_values = st.one_of(
    _json_scalars,
    st.lists(_json_scalars, max_size=4),
    # Three plausible numbers, one of them replaced by anything.
    st.builds(lambda i, v: [v if j == i else (0.5, 1, 0.75)[j] for j in range(3)], st.integers(0, 2), _json_scalars),
    st.lists(st.lists(st.floats(0.1, 1.0), min_size=3, max_size=3), min_size=1, max_size=1),
    st.dictionaries(st.text(max_size=2), st.integers(0, 2), max_size=1),
)


# -- JSON round trip -------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(atmos.PRESETS))
def test_preset_json_round_trip_is_bit_identical(tmp_path, name):
    """Writing a preset with to_json and reading it with load_atmosphere gives bit-identical leaves."""
    atm = atmos.preset(name)
    path = tmp_path / f"{name}.json"
    text = atm.to_json(path)
    assert path.read_text(encoding="utf-8") == text
    again = atmos.load_atmosphere(path)
    for key in atmos.PARAMETER_KEYS:
        assert _bit_identical(getattr(atm, key), getattr(again, key)), key


@SETTINGS
@given(data=valid_atmosphere_dicts())
def test_random_atmosphere_json_round_trip_is_bit_identical(tmp_path_factory, data):
    """Any valid atmosphere survives to_json -> load_atmosphere with bit-identical float64 leaves."""
    atm = atmos.Atmosphere(**data)
    path = tmp_path_factory.mktemp("rt") / "atm.json"
    atm.to_json(path)
    again = atmos.load_atmosphere(path)
    for key in atmos.PARAMETER_KEYS:
        assert _bit_identical(getattr(atm, key), getattr(again, key)), key


def test_to_json_is_schema_ordered_and_complete():
    """to_json writes every schema key, in schema order, as plain numbers or lists of 3."""
    data = json.loads(atmos.preset("oneil").to_json())
    assert tuple(data) == atmos.PARAMETER_KEYS
    for p in atmos.PARAMETERS:
        value = data[p.key]
        if p.shape == ():
            assert isinstance(value, float)
        else:
            assert isinstance(value, list) and len(value) == 3 and all(isinstance(v, float) for v in value)


def test_load_atmosphere_accepts_preset_names_overrides_and_scene_files(tmp_path):
    """load_atmosphere reads a preset name, a preset with overrides, and a scene's atmosphere entry."""
    (tmp_path / "name.json").write_text('"oneil"')
    assert atmos.load_atmosphere(tmp_path / "name.json").to_dict() == atmos.preset("oneil").to_dict()
    (tmp_path / "over.json").write_text('{"preset": "oneil", "g": 0.5}')
    assert atmos.load_atmosphere(tmp_path / "over.json").to_dict() == atmos.preset("oneil", g=0.5).to_dict()
    (tmp_path / "scene.json").write_text('{"atmosphere": {"K_M": 0.001}, "camera": {}}')
    assert float(atmos.load_atmosphere(tmp_path / "scene.json").K_M) == 0.001


def test_rgb_scalar_means_same_in_every_channel():
    """A scalar for an RGB parameter is broadcast to all three channels."""
    atm = atmos.Atmosphere(sun_intensity=7)
    assert atm.sun_intensity.shape == (3,)
    assert atm.sun_intensity.tolist() == [7.0, 7.0, 7.0]


def test_unknown_key_and_cross_field_rule_raise_parameter_error():
    """Unknown keys and atmosphere_radius <= planet_radius raise ParameterError naming the field."""
    with pytest.raises(atmos.ParameterError) as e:
        atmos.Atmosphere(k_r=1.0)
    assert e.value.field == "k_r"
    with pytest.raises(atmos.ParameterError) as e:
        atmos.Atmosphere(planet_radius=100.0, atmosphere_radius=100.0)
    assert e.value.field == "atmosphere_radius"
    with pytest.raises(atmos.ParameterError) as e:
        atmos.preset("earth").replace(g=1.5)
    assert e.value.field == "g"


def test_errors_carry_field_and_rule():
    """Every input error is a ValueError with .field, .rule and the message 'field: rule'."""
    for cls in (atmos.ParameterError, atmos.SceneError, atmos.ImageFileError):
        err = cls("camera.fov_deg", "must be in (0, 180)")
        assert isinstance(err, atmos.InputError) and isinstance(err, ValueError)
        assert (err.field, err.rule, str(err)) == ("camera.fov_deg", "must be in (0, 180)", "camera.fov_deg: must be in (0, 180)")


def test_unknown_preset_and_unknown_parameter_lookup_raise():
    """Unknown preset names and unknown schema keys raise ParameterError."""
    with pytest.raises(atmos.ParameterError) as e:
        atmos.preset("mars")
    assert e.value.field == "atmosphere"
    with pytest.raises(atmos.ParameterError) as e:
        atmos.parameter("nope")
    assert e.value.field == "nope"


# -- JSON Schema -----------------------------------------------------------------------


def test_json_schema_is_valid_draft_2020_12():
    """json_schema() is itself a valid draft 2020-12 JSON Schema."""
    schema = atmos.json_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    jsonschema.Draft202012Validator.check_schema(schema)
    assert jsonschema.validators.validator_for(schema) is jsonschema.Draft202012Validator


def test_json_schema_covers_every_parameter():
    """The schema has one property per parameter (plus the preset name) and forbids others."""
    schema = atmos.json_schema()
    assert schema["additionalProperties"] is False
    assert set(schema["properties"]) == set(atmos.PARAMETER_KEYS) | {"preset"}
    for p in atmos.PARAMETERS:
        default = schema["properties"][p.key]["default"]
        assert default == (list(p.default) if isinstance(p.default, tuple) else p.default)


@pytest.mark.parametrize("name", sorted(atmos.PRESETS))
def test_presets_validate_against_schema(validator, name):
    """Every preset's to_dict(), its name with overrides, and the schema defaults validate."""
    validator.validate(atmos.preset(name).to_dict())
    validator.validate({"preset": name, "g": 0.5})
    validator.validate({})
    defaults = json.loads(json.dumps({p.key: p.default for p in atmos.PARAMETERS}))
    validator.validate(defaults | {"wavelengths": 0.55})


@pytest.mark.parametrize(
    "document",
    [
        pytest.param({"K_R": -1e-6}, id="negative-K_R"),
        pytest.param({"g": 1.0}, id="g=1"),
        pytest.param({"g": -1}, id="g=-1"),
        pytest.param({"H_R": 0}, id="H_R=0"),
        pytest.param({"planet_radius": 0.0}, id="planet_radius=0"),
        pytest.param({"wavelengths": [0.6, 0.5, -0.4]}, id="negative-wavelength"),
        pytest.param({"wavelengths": []}, id="no-wavelengths"),
        pytest.param({"wavelengths": [0.5] * 65}, id="65-wavelengths"),
        pytest.param({"wavelengths": [0.6, 0.5], "sun_intensity": [1, 2, 3]}, id="3-values-for-2-wavelengths"),
        pytest.param({"sun_intensity": [1, 2, 3, 4]}, id="4-values-for-the-default-3"),
        pytest.param({"preset": "earth", "wavelengths": [0.6, 0.5, 0.4, 0.3], "K_O": [0, 0]}, id="preset-mismatch"),
        pytest.param({"wavelengths": [True, 0.5, 0.4]}, id="bool-in-vector"),
        pytest.param({"wavelengths": ["0.6", "0.5", "0.4"]}, id="strings-in-vector"),
        pytest.param({"sun_intensity": -1}, id="negative-scalar-for-vector"),
        pytest.param({"K_M": "0.001"}, id="string-scalar"),
        pytest.param({"K_M": True}, id="bool-scalar"),
        pytest.param({"K_M": None}, id="null-scalar"),
        pytest.param({"g": [0.5]}, id="list-for-scalar"),
        pytest.param({"k_r": 1.0}, id="unknown-key"),
        pytest.param({"preset": "mars"}, id="unknown-preset"),
        pytest.param({"preset": 3}, id="non-string-preset"),
        pytest.param([], id="not-an-object"),
        # Beyond what the float32 renderer represents (issue 11): each would render NaN or inf.
        pytest.param({"K_R": 1e308}, id="K_R-1e308"),
        pytest.param({"K_M": 1e11}, id="K_M-above-1e10"),
        pytest.param({"sun_intensity": 1e308}, id="sun_intensity-1e308"),
        pytest.param({"surface_color": [0, 0, 1e21]}, id="surface_color-above-1e20"),
        pytest.param({"wavelengths": 1e-30}, id="wavelengths-1e-30"),
        pytest.param({"wavelengths": [0.6, 0.5, 1e39]}, id="wavelength-not-a-float32"),
        pytest.param({"g": 0.9999}, id="g=0.9999"),
        pytest.param({"H_R": 1e-7}, id="H_R-below-1e-6"),
        pytest.param({"H_M": 1e308}, id="H_M-1e308"),
        pytest.param({"planet_radius": 1e-30}, id="planet_radius-1e-30"),
        pytest.param({"atmosphere_radius": 1e10}, id="atmosphere_radius-above-1e9"),
    ],
)
def test_bad_documents_fail_schema_and_loader(validator, document):
    """Out-of-bounds, ill-typed and unknown-key documents fail both the schema and Atmosphere.from_dict."""
    assert not validator.is_valid(document)
    with pytest.raises(atmos.ParameterError):
        atmos.Atmosphere.from_dict(document)


def _boundary_values(p: atmos.Parameter):
    """(value, valid) pairs at, just inside and just outside each finite bound."""
    cases = []
    if p.lower is not None:
        cases += [
            (p.lower, not p.lower_open),
            (float(np.nextafter(p.lower, math.inf)), True),
            (float(np.nextafter(p.lower, -math.inf)), False),
        ]
    if p.upper is not None:
        cases += [
            (p.upper, not p.upper_open),
            (float(np.nextafter(p.upper, -math.inf)), True),
            (float(np.nextafter(p.upper, math.inf)), False),
        ]
    return cases


@pytest.mark.parametrize("p", atmos.PARAMETERS, ids=lambda p: p.key)
def test_schema_bounds_agree_with_check(validator, p):
    """At each bound, just inside and just outside it, the schema and Parameter.check agree and are right."""
    cases = _boundary_values(p)
    assert cases, "every parameter has at least one bound"
    for value, valid in cases:
        forms = [value] if p.shape == () else [value, [value, p.default[1], p.default[2]], [p.default[0], p.default[1], value]]
        for form in forms:
            assert validator.is_valid({p.key: form}) is valid, (form, valid)
            assert _accepted_by_check(p, form) is valid, (form, valid)


@pytest.mark.parametrize("p", atmos.PARAMETERS, ids=lambda p: p.key)
def test_bounds_text_matches_bounds(p):
    """bounds_text() writes the interval with brackets matching open/closed bounds."""
    text = p.bounds_text()
    assert text[0] == ("(" if p.lower is None or p.lower_open else "[")
    assert text[-1] == (")" if p.upper is None or p.upper_open else "]")
    assert ("-∞" in text) is (p.lower is None) and ("∞)" in text) is (p.upper is None)


@settings(SETTINGS, max_examples=fuzz_examples(300))
@given(p=st.sampled_from(atmos.PARAMETERS), value=_json_values)
@example(p=atmos.parameter("wavelengths"), value=[True, 0.5, 0.5])
@example(p=atmos.parameter("sun_intensity"), value=["1", "1", "1"])
@example(p=atmos.parameter("g"), value=False)
def test_schema_and_check_agree_on_arbitrary_json_values(validator, p, value):
    """For arbitrary JSON values, the schema accepts a parameter value exactly when Parameter.check does."""
    assert validator.is_valid({p.key: value}) is _accepted_by_check(p, value), value


@SETTINGS
@given(data=valid_atmosphere_dicts())
def test_valid_atmospheres_validate_against_schema(validator, data):
    """Every document Atmosphere accepts validates, as does its to_dict()."""
    validator.validate(data)
    validator.validate(atmos.Atmosphere(**data).to_dict())


@pytest.mark.parametrize("p", atmos.PARAMETERS, ids=lambda p: p.key)
@pytest.mark.parametrize(
    "bad",
    [True, False, None, "1", b"1", [1, 2], [[1, 2, 3]], {"a": 1}, [True, 1, 1], ["1", "1", "1"], 10**400, 1j],
    ids=["true", "false", "none", "str", "bytes", "len2", "nested", "dict", "bool-in-list", "str-in-list", "huge-int", "complex"],
)
def test_check_rejects_non_numbers(p, bad):
    """Parameter.check rejects bools, strings, bytes, None, complex, wrong shapes and overflowing ints."""
    if p.key == "wavelengths" and bad == [1, 2]:
        bad = [1] * (atmos.MAX_CHANNELS + 1)  # any count from 1 to 64 is a spectrum: 65 is the wrong length
    with pytest.raises(atmos.ParameterError) as e:
        p.check(bad)
    assert e.value.field == p.key


@pytest.mark.parametrize("p", atmos.PARAMETERS, ids=lambda p: p.key)
def test_check_accepts_numpy_and_jax_numbers(p):
    """Parameter.check accepts NumPy and concrete JAX numbers and returns float64 of the schema shape."""
    default = np.asarray(p.default)
    for value in (default, default.astype(np.float32), jnp.asarray(default), default.tolist()):
        out = p.check(value)
        assert out.dtype == np.float64 and out.shape == p.shape
    if p.shape == (3,):
        assert p.check([jnp.float32(v) for v in p.default]).shape == (3,)


# -- reparameterisation ----------------------------------------------------------------


@SETTINGS
@given(st.data())
def test_unconstrained_round_trip(data):
    """from_unconstrained(to_unconstrained(x)) is x for valid x of moderate size (NumPy, float64)."""
    p = data.draw(st.sampled_from(atmos.PARAMETERS))
    x = data.draw(_valid_scalar(p, max_value=1e12).filter(lambda v: p.lower is None or v - p.lower > 1e-300))
    if p.transform == "tanh":
        x = data.draw(st.floats(p.lower + 1e-9, p.upper - 1e-9))
    x = np.float64(x)
    back = p.from_unconstrained(p.to_unconstrained(x))
    np.testing.assert_allclose(back, x, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("p", atmos.PARAMETERS, ids=lambda p: p.key)
def test_unconstrained_round_trip_of_presets_in_jax(p):
    """The round trip holds in JAX too, for both presets' values."""
    for name in atmos.PRESETS:
        x = np.asarray(atmos.PRESETS[name][p.key], dtype=np.float64)
        if p.transform == "log" and np.any(x == p.lower):
            continue  # log(0) = -inf: a closed lower bound is only approached
        back = p.from_unconstrained(p.to_unconstrained(jnp.asarray(x)))
        np.testing.assert_allclose(np.asarray(back), x, rtol=1e-5)


EXTREME_U = [-1e308, -800.0, -120.0, -30.0, -1.0, 0.0, 1.0, 30.0, 120.0, 800.0, 1e308]


@pytest.mark.parametrize("p", atmos.PARAMETERS, ids=lambda p: p.key)
@pytest.mark.parametrize("u", EXTREME_U)
def test_from_unconstrained_is_always_valid(p, u):
    """from_unconstrained of any finite u, including ±30 and beyond, passes check() in float64, float32 and JAX."""
    with np.errstate(over="ignore"):
        values = [p.from_unconstrained(np.float64(u)), p.from_unconstrained(np.full(p.shape, u))]
    for dtype in {jnp.float32, jnp.float64 if jax.config.jax_enable_x64 else jnp.float32}:
        largest = float(jnp.finfo(dtype).max)
        values.append(p.from_unconstrained(jnp.asarray(np.clip(u, -largest, largest), dtype=dtype)))
    for x in values:
        p.check(np.broadcast_to(np.asarray(x, dtype=np.float64), p.shape))


@SETTINGS
@given(p=st.sampled_from(atmos.PARAMETERS), u=st.floats(allow_nan=False, allow_infinity=False))
def test_from_unconstrained_of_any_finite_u_is_valid(p, u):
    """For every finite float u, from_unconstrained(u) is accepted by check()."""
    with np.errstate(over="ignore"):
        x = p.from_unconstrained(np.float64(u))
    p.check(np.broadcast_to(x, p.shape))


@pytest.mark.parametrize("p", [p for p in atmos.PARAMETERS if p.transform != "identity"], ids=lambda p: p.key)
def test_from_unconstrained_has_finite_gradient(p):
    """The reparameterisation is differentiable with a positive slope at moderate u."""
    for u in (-3.0, 0.0, 3.0):
        grad = jax.grad(lambda v: p.from_unconstrained(v))(jnp.asarray(u))
        assert np.isfinite(grad) and grad > 0


# -- docs and CLI ----------------------------------------------------------------------


def test_readme_table_matches_schema():
    """The README's parameter table (between the schema-table markers) equals markdown_table()."""
    text = README.read_text(encoding="utf-8")
    assert TABLE_START in text and TABLE_END in text, "README.md lost its schema-table markers"
    table = text.split(TABLE_START, 1)[1].split(TABLE_END, 1)[0]
    assert table.strip() == atmos.markdown_table().strip()


def test_markdown_table_has_a_row_per_parameter():
    """markdown_table() has a header, a rule and one row per parameter, in schema order."""
    lines = atmos.markdown_table().splitlines()
    assert len(lines) == 2 + len(atmos.PARAMETERS)
    for line, p in zip(lines[2:], atmos.PARAMETERS, strict=True):
        assert line.startswith(f"| `{p.key}` |") and p.bounds_text() in line


def test_cli_schema_prints_the_json_schema(capsys):
    """`atmos schema` prints valid JSON equal to json_schema()."""
    assert main(["schema"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert json.loads(out) == atmos.json_schema()


def test_cli_schema_markdown_prints_the_table(capsys):
    """`atmos schema --markdown` prints markdown_table()."""
    assert main(["schema", "--markdown"]) == 0
    out, _ = capsys.readouterr()
    assert out.strip() == atmos.markdown_table()


# -- cameras and render arguments the renderer cannot represent (issue 11) -------------


def _camera(**changes):
    return {"position": [0, 0, 20000], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_deg": 45, "width": 8, "height": 6,
            **changes}


def _render_rays(origins=((0.0, 0.0, 7000.0),), directions=((0.0, 0.0, -1.0),), **kwargs):
    return lambda: atmos.render_rays(atmos.preset("earth"), np.array(origins), np.array(directions), [0, 0, 1], **kwargs)


def _render(**kwargs):
    camera = atmos.Camera(**_camera())
    return lambda: atmos.render(atmos.preset("earth"), camera, [0, 0, 1], **kwargs)


@pytest.mark.parametrize(
    ("make", "field", "words"),
    [
        pytest.param(lambda: atmos.Camera(**_camera(position=[0, 0, 1e300])), "camera.position", "1e+12 km", id="position-1e300"),
        pytest.param(lambda: atmos.Camera(**_camera(look_at=[1e13, 0, 0])), "camera.look_at", "1e+12 km", id="look-at-1e13"),
        pytest.param(lambda: atmos.Camera(**_camera(look_at=[0, 0, 19999.99997])), "camera.look_at", "float32",
                     id="look-at-equal-in-float32"),
        pytest.param(lambda: atmos.Camera(**_camera(look_at=[0, 0.0001, 19999.999])), "camera.look_at", "float32",
                     id="look-direction-off-in-float32"),
        pytest.param(lambda: atmos.Camera(**_camera(fov_deg=179.999999999)), "camera.fov_deg", "float32",
                     id="fov-180-in-float32"),
        pytest.param(lambda: atmos.Camera(**_camera(width=32768, height=32768)), "camera.width", str(1 << 25),
                     id="pixels-32768-squared"),
        pytest.param(lambda: atmos.Camera(**_camera(width=8193, height=4096)), "camera.width", str(1 << 25),
                     id="pixels-just-above-2^25"),
        pytest.param(lambda: atmos.Camera(**_camera(up=[0, 1e-308, 1e308])), "camera.up", "parallel",
                     id="huge-up-parallel"),
        pytest.param(_render_rays(origins=[[0, 0, np.nan]]), "origins", "finite", id="nan-origin"),
        pytest.param(_render_rays(origins=[[0, 0, np.inf]]), "origins", "finite", id="inf-origin"),
        pytest.param(_render_rays(origins=[[0, 0, 2e12]]), "origins", "1e+12 km", id="far-origin"),
        pytest.param(_render_rays(directions=[[0, np.nan, -1]]), "directions", "finite", id="nan-direction"),
        pytest.param(_render_rays(directions=[[0, -np.inf, 0]]), "directions", "finite", id="inf-direction"),
        pytest.param(_render_rays(directions=[[0, 0, -2]]), "directions", "unit", id="non-unit-direction"),
        pytest.param(_render(tile_size=0), "tile_size", ">= 1", id="tile-size-0"),
        pytest.param(_render(tile_size=-3), "tile_size", ">= 1", id="tile-size-negative"),
        pytest.param(_render(tile_size=2.5), "tile_size", "whole number", id="tile-size-float"),
        pytest.param(_render(tile_size=True), "tile_size", "whole number", id="tile-size-bool"),
        pytest.param(_render(quadrature="gauss", view_steps=4096), "view_steps", "at most 256", id="gauss-4096-view-steps"),
        pytest.param(_render(quadrature="gauss", view_steps=257), "view_steps", "at most 256", id="gauss-257-view-steps"),
        pytest.param(_render(quadrature="gauss", sun_steps=1024), "sun_steps", "at most 256", id="gauss-1024-sun-steps"),
        pytest.param(_render_rays(quadrature="gauss", view_steps=1024), "view_steps", "at most 256", id="gauss-rays-1024"),
        pytest.param(lambda: atmos.render(atmos.preset("earth"), atmos.Camera(**_camera()), [0, 0, 0]),
                     "sun_direction", "zero", id="zero-sun"),
    ],
)
def test_inputs_the_float32_renderer_cannot_represent_raise_scene_error(make, field, words):
    """Cameras, rays and render arguments that the float32 renderer cannot represent (or that
    would exhaust memory or time) raise SceneError naming the field and the rule, within a
    second and before any rendering."""
    import time

    start = time.perf_counter()
    with pytest.raises(atmos.SceneError) as e:
        make()
    assert time.perf_counter() - start < 1.0
    assert e.value.field == field and words in e.value.rule, e.value


def test_limits_at_the_bounds_are_accepted():
    """Exactly at each new limit the input is valid: 2^25 pixels, a camera 1e12 km out, gauss
    with 256 view steps (its table cached), a look_at 1 km from a camera at 1000 km."""
    atmos.Camera(**_camera(width=8192, height=4096))
    atmos.Camera(**_camera(position=[0, 0, 1e12]))
    atmos.Camera(**_camera(position=[0, 0, 1000], look_at=[0, 0, 999]))
    camera = atmos.Camera(**_camera(up=[1e308, 1e308, 0], width=4, height=2))  # scaled, not overflowing
    assert np.all(np.isfinite(np.asarray(atmos.camera_rays(camera)[1])))
    assert atmos._render.check_steps(256, 256, "gauss") == (256, 256)


def test_a_scene_keeps_the_sun_vector_it_was_given():
    """The renderer scales the sun direction on the host; the scene keeps the vector as given."""
    scene = atmos.Scene.from_dict({"atmosphere": "earth", "camera": _camera(), "sun_direction": [1e39, 0, 0]})
    assert scene.sun_direction.tolist() == [1e39, 0.0, 0.0]
    assert json.loads(scene.to_json())["sun_direction"] == [1e39, 0.0, 0.0]


@pytest.mark.parametrize("document", [
    {"wavelengths": [0.6, 0.5]},
    {"wavelengths": [0.6, 0.5, 0.4, 0.3], "sun_intensity": [1, 2, 3, 4], "surface_albedo": 0.2},
    {"wavelengths": [0.55]},
    {"preset": "oneil", "wavelengths": [0.4 + 0.01 * k for k in range(64)]},
    {"wavelengths": 0.55, "K_O": [0, 0, 1e-6]},
], ids=["two", "four", "one", "preset-64", "scalar-wavelength"])
def test_spectral_documents_pass_schema_and_loader(validator, document):
    """Documents with 1 to 64 wavelengths and per-channel values of that count pass the schema and the loader,
    with every per-channel value of that length."""
    assert validator.is_valid(document)
    atm = atmos.Atmosphere.from_dict(document)
    channels = len(atm.wavelengths)
    assert all(np.shape(getattr(atm, p.key)) == (channels,) for p in atmos.PARAMETERS if p.per_channel)
