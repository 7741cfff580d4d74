"""A stand-in for the Unreal Editor's ``unreal`` Python module: just what an exported
SkyAtmosphere script uses, so that the script runs outside the editor.

The one SkyAtmosphereComponent in the "level" starts with the values of
USkyAtmosphereComponent's constructor (Engine/Source/Runtime/Engine/Private/Components/
SkyAtmosphereComponent.cpp, UE 4.26–5.x); ``set_editor_property`` accepts only the
component's real property names (the Python names of its UPROPERTYs) with a value of the
property's type, as the editor does, and records each call.
"""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class LinearColor:
    r: float = 0.0
    g: float = 0.0
    b: float = 0.0
    a: float = 0.0


@dataclasses.dataclass
class Color:
    """8-bit colour (``FColor``): channels are integers in [0, 255]."""

    r: int = 0
    g: int = 0
    b: int = 0
    a: int = 0

    def __post_init__(self):
        for value in (self.r, self.g, self.b, self.a):
            if not (isinstance(value, int) and 0 <= value <= 255):
                raise TypeError(f"unreal.Color channels are integers in [0, 255], got {value!r}")


@dataclasses.dataclass
class TentDistribution:
    tip_altitude: float = 0.0
    tip_value: float = 0.0
    width: float = 1.0


#: USkyAtmosphereComponent's constructor values, by Python property name.
_RAYLEIGH_RAW = (0.005802, 0.013558, 0.033100)
_OZONE_RAW = (0.000650, 0.001881, 0.000085)
CONSTRUCTOR_DEFAULTS = {
    "bottom_radius": 6360.0,
    "atmosphere_height": 6420.0 - 6360.0,
    "ground_albedo": Color(170, 170, 170, 255),
    "multi_scattering_factor": 1.0,
    "rayleigh_scattering": LinearColor(*(c / _RAYLEIGH_RAW[2] for c in _RAYLEIGH_RAW), 1.0),
    "rayleigh_scattering_scale": _RAYLEIGH_RAW[2],
    "rayleigh_exponential_distribution": 8.0,
    "mie_scattering": LinearColor(1.0, 1.0, 1.0, 1.0),
    "mie_scattering_scale": 0.003996,
    "mie_absorption": LinearColor(1.0, 1.0, 1.0, 1.0),
    "mie_absorption_scale": 0.000444,
    "mie_anisotropy": 0.8,
    "mie_exponential_distribution": 1.2,
    "other_absorption": LinearColor(*(c / _OZONE_RAW[1] for c in _OZONE_RAW), 1.0),
    "other_absorption_scale": _OZONE_RAW[1],
    "other_tent_distribution": TentDistribution(25.0, 1.0, 15.0),
}


class SkyAtmosphereComponent:
    def __init__(self):
        self.properties = dict(CONSTRUCTOR_DEFAULTS)
        self.calls: list[tuple[str, object]] = []
        self.modified = False
        self.owner = None

    def set_editor_property(self, name, value):
        if name not in self.properties:
            raise AttributeError(f"SkyAtmosphereComponent has no property {name!r}")
        expected = type(self.properties[name])
        if expected is float:
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise TypeError(f"{name} takes a float, got {type(value).__name__}")
            value = float(value)
        elif not isinstance(value, expected):
            raise TypeError(f"{name} takes a {expected.__name__}, got {type(value).__name__}")
        if not self.modified:
            raise RuntimeError("set_editor_property before modify(): not undoable")
        self.properties[name] = value
        self.calls.append((name, value))

    def get_editor_property(self, name):
        return self.properties[name]

    def modify(self):
        self.modified = True

    def get_name(self):
        return "SkyAtmosphereComponent0"

    def get_owner(self):
        return self.owner


class _Actor:
    def __init__(self, label, component=None):
        self.label, self.component = label, component
        if component is not None:
            component.owner = self

    def get_actor_label(self):
        return self.label

    def get_component_by_class(self, cls):
        return self.component if cls is SkyAtmosphereComponent else None


class EditorActorSubsystem:
    actors: list = []

    def get_all_level_actors(self):
        return list(self.actors)


def get_editor_subsystem(cls):
    return cls()


class ScopedEditorTransaction:
    open_transactions: list[str] = []

    def __init__(self, description):
        self.description = description

    def __enter__(self):
        self.open_transactions.append(self.description)
        return self

    def __exit__(self, *exc):
        self.open_transactions.remove(self.description)
        return False


LOG: list[str] = []


def log(message):
    LOG.append(str(message))


def new_level(*labels_with_sky: str, others: tuple[str, ...] = ("Floor", "DirectionalLight")):
    """Set the level's actors: ``others`` without a sky, then one SkyAtmosphereComponent per label.
    Returns the components, in order."""
    components = [SkyAtmosphereComponent() for _ in labels_with_sky]
    EditorActorSubsystem.actors = ([_Actor(label) for label in others]
                                   + [_Actor(label, c) for label, c in zip(labels_with_sky, components)])
    LOG.clear()
    return components
