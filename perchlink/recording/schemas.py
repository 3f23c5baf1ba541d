"""JSON encoding and JSON Schemas of the recorded topics.

Every JSON topic perchlink writes carries a ``jsonschema`` schema (draft 2020-12, ``"type": "object"``
with a property for every field), which is what Foxglove and PlotJuggler use to list and plot
fields. Schemas are looked up by name in a process-wide registry (:func:`register`, :func:`get`), so
every sink (MCAP, rerun, ...) sees the same definitions.

Float fields use ``"type": "number"``; a NaN or infinite value is written as ``null`` (JSON has no
NaN). Single types, not ``["number", "null"]``, keep the schemas within what viewers understand.
"""

from __future__ import annotations

import json
import math
from typing import Any

JSON_SCHEMA_DRAFT = "https://json-schema.org/draft/2020-12/schema"

#: Topics written by :class:`~perchlink.recording.Recorder`.
STATE_TOPIC = "/sim/state"
COMMAND_TOPIC = "/sim/command"
EVENT_TOPIC = "/sim/event"
RAW_TOPICS = {"out": "/mavlink/raw/out", "in": "/mavlink/raw/in"}
#: Message encoding and schema of the raw MAVLink channels (one wire frame per message).
RAW_ENCODING = "mavlink"
RAW_SCHEMA_NAME = "mavlink.frame"
RAW_SCHEMA_ENCODING = "mavlink-frame"
RAW_SCHEMA_TEXT = (
    b"One MAVLink 1 or 2 wire frame per message, exactly as sent or received (header, payload, CRC and "
    b"signature if any); dialect ardupilotmega. Channel metadata 'direction' is 'out' (sent by the "
    b"vehicle/simulator) or 'in' (received). Publish time is the wall-clock time in ns since the Unix "
    b"epoch, so that a .tlog can be rebuilt from it."
)

SCHEMA_STATE = "perchlink.SimState"
SCHEMA_COMMAND = "perchlink.SimCommand"
SCHEMA_EVENT = "perchlink.SimEvent"

# ---------------------------------------------------------------- JSON encoding

try:  # orjson is several times faster and writes NaN/inf as null by itself
    import orjson as _orjson
except ImportError:  # pragma: no cover - exercised through _stdlib_dumps in the tests
    _orjson = None


def _default(o: Any) -> Any:
    """Numpy scalars and arrays, bytes, tuples-like objects: to plain JSON values."""
    tolist = getattr(o, "tolist", None)
    if tolist is not None:
        return tolist()
    if isinstance(o, (bytes, bytearray, memoryview)):
        return bytes(o).decode("utf-8", "backslashreplace")
    if isinstance(o, (set, frozenset)):
        return list(o)
    raise TypeError(f"cannot record a value of type {type(o).__name__}")


def _finite(o: Any) -> Any:
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    tolist = getattr(o, "tolist", None)
    if tolist is not None:
        return _finite(tolist())
    return o


_encoder = json.JSONEncoder(separators=(",", ":"), allow_nan=False, ensure_ascii=False, default=_default)


def _stdlib_dumps(obj: dict) -> bytes:
    try:
        return _encoder.encode(obj).encode()
    except ValueError:  # NaN or inf somewhere: rare, so only then pay for the walk
        return _encoder.encode(_finite(obj)).encode()


if _orjson is not None:
    _OPT = _orjson.OPT_SERIALIZE_NUMPY | _orjson.OPT_NON_STR_KEYS

    def dumps(obj: dict) -> bytes:
        """Compact JSON bytes; NaN and infinities become null; numpy values are accepted."""
        return _orjson.dumps(obj, option=_OPT, default=_default)

    loads = _orjson.loads
else:  # pragma: no cover
    dumps = _stdlib_dumps
    loads = json.loads

# ---------------------------------------------------------------- registry

_REGISTRY: dict[str, dict] = {}


def register(name: str, schema: dict) -> None:
    """Register (or replace) the JSON Schema called ``name``."""
    _REGISTRY[name] = schema


def get(name: str) -> dict | None:
    """The registered JSON Schema called ``name``, or None (Foxglove's own for ``foxglove.*`` names)."""
    s = _REGISTRY.get(name)
    if s is None and name.startswith("foxglove."):
        from .foxglove import schemas as foxglove_schemas

        s = foxglove_schemas().get(name)
        if s is not None:
            _REGISTRY[name] = s
    return s


def _num(desc: str) -> dict:
    return {"type": "number", "description": desc}


#: Known /sim/state fields: SI units, radians, body axes (x forward, z down) about the cg.
STATE_FIELDS: dict[str, str] = {
    "t": "simulation time [s]",
    "u": "body-axis velocity, x (forward) [m/s]",
    "w": "body-axis velocity, z (down) [m/s]",
    "q": "pitch rate [rad/s]",
    "theta": "pitch attitude [rad]",
    "x": "position north/forward, earth axes [m]",
    "z": "position down, earth axes [m] (altitude = -z)",
    "h": "altitude above the origin [m]",
    "V": "airspeed [m/s]",
    "alpha": "angle of attack [rad]",
    "gamma": "flight-path angle [rad]",
    "iota_cmd": "commanded outer-wing incidence [rad]",
    "iota": "outer-wing incidence, actual [rad]",
    "theta_b_cmd": "commanded tail-boom angle [rad]",
    "theta_b": "tail-boom angle, actual [rad]",
    "theta_t_cmd": "commanded tail angle w.r.t. the boom [rad]",
    "theta_t": "tail angle w.r.t. the boom, actual [rad]",
    "delta_e_cmd": "commanded elevator deflection [rad]",
    "delta_e": "elevator deflection, actual [rad]",
    "delta_a_cmd": "commanded aileron (symmetric) deflection [rad]",
    "delta_a": "aileron (symmetric) deflection, actual [rad]",
    "throttle_cmd": "commanded throttle [0..1]",
    "throttle": "throttle, actual [0..1]",
    "thrust": "propeller thrust [N]",
    "fx": "total force, body x [N]",
    "fz": "total force, body z [N]",
    "my": "total pitching moment about the cg [N m]",
    "CL": "lift coefficient [-]",
    "CD": "drag coefficient [-]",
    "Cm": "pitching-moment coefficient about the cg [-]",
    "mass": "mass [kg]",
    "x_cg": "cg position, x [m] (geometry frame of the aircraft file)",
    "z_cg": "cg position, z [m] (geometry frame of the aircraft file)",
    "iy": "pitch moment of inertia about the cg [kg m^2]",
}

COMMAND_FIELDS: dict[str, str] = {
    "iota": "outer-wing incidence command [rad]",
    "theta_b": "tail-boom angle command [rad]",
    "theta_t": "tail angle command [rad]",
    "delta_e": "elevator command [rad]",
    "delta_a": "aileron (symmetric) command [rad]",
    "throttle": "throttle command [0..1]",
}

_SEQ = {"type": "integer", "minimum": 0, "description": "per-topic sequence number, from 0"}


def _sim_schema(title: str, description: str, fields: dict[str, str], extra: dict | None = None) -> dict:
    props = {k: _num(v) for k, v in fields.items()}
    props["_seq"] = dict(_SEQ)
    props.update(extra or {})
    return {
        "$schema": JSON_SCHEMA_DRAFT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": ["_seq"],
        "additionalProperties": {"type": "number", "description": "additional numeric quantity"},
    }


register(SCHEMA_STATE, _sim_schema(
    SCHEMA_STATE,
    "Longitudinal state of the simulated aircraft, one message per physics step. SI units and "
    "radians; additional numeric fields are allowed. null means NaN.",
    STATE_FIELDS,
))
register(SCHEMA_COMMAND, _sim_schema(
    SCHEMA_COMMAND,
    "Actuator commands as they reach the simulator (from a scenario, a controller or MAVLink). "
    "SI units and radians; additional numeric fields are allowed.",
    COMMAND_FIELDS,
    {"source": {"type": "string", "description": "where the command came from"}},
))
register(SCHEMA_EVENT, {
    "$schema": JSON_SCHEMA_DRAFT,
    "title": SCHEMA_EVENT,
    "description": "Something that happened once: a phase change, a mode switch, a warning, an error.",
    "type": "object",
    "properties": {
        "kind": {"type": "string", "description": "short machine-readable kind, e.g. 'phase', 'warning'"},
        "text": {"type": "string", "description": "human-readable text"},
        "_seq": dict(_SEQ),
    },
    "required": ["kind", "text", "_seq"],
    "additionalProperties": True,
})

# ---------------------------------------------------------------- inferred schemas


def _infer(value: Any) -> dict:
    if isinstance(value, bool):
        return {"type": "boolean"}
    if isinstance(value, int):
        return {"type": "integer"}
    if isinstance(value, float) or value is None:
        return {"type": "number"}
    if isinstance(value, str):
        return {"type": "string"}
    if isinstance(value, dict):
        return {"type": "object", "properties": {str(k): _infer(v) for k, v in value.items()}}
    if isinstance(value, (list, tuple)):
        return {"type": "array", "items": _infer(value[0]) if value else {}}
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return _infer(tolist())
    return {"type": "string"}


def infer_schema(name: str, sample: dict) -> dict:
    """A schema for a generic topic, from its first payload (more fields are allowed later)."""
    return {
        "$schema": JSON_SCHEMA_DRAFT,
        "title": name,
        "type": "object",
        "properties": {str(k): _infer(v) for k, v in sample.items()},
        "additionalProperties": True,
    }


def schema_name_for_topic(topic: str) -> str:
    return "perchlink" + topic.replace("/", ".") if topic.startswith("/") else "perchlink." + topic


# ---------------------------------------------------------------- MAVLink

_INT_RANGE = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}


def _base_type(t: str) -> str:
    # pymavlink spells HEARTBEAT.mavlink_version 'uint8_t_mavlink_version'
    for k in ("uint64_t", "uint32_t", "uint16_t", "uint8_t", "int64_t", "int32_t", "int16_t", "int8_t"):
        if t.startswith(k):
            return k
    return t


class MavlinkType:
    """What the recorder needs for one MAVLink message class: its fields, schema and a converter."""

    __slots__ = ("name", "schema_name", "fields", "str_fields", "array_fields", "msgid")

    def __init__(self, cls: type):
        self.name: str = cls.msgname
        self.msgid: int = cls.id
        dialect = cls.__module__.rsplit(".", 1)[-1]
        self.schema_name = f"mavlink.{dialect}.{self.name}"
        types = dict(zip(cls.fieldnames, cls.fieldtypes))
        self.fields: tuple[str, ...] = tuple(cls.fieldnames)
        self.str_fields = tuple(f for f in self.fields if types[f] == "char")
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
        self.array_fields = tuple(f for f in self.fields if types[f] != "char" and lengths.get(f, 0))
        if get(self.schema_name) is None:
            register(self.schema_name, mavlink_schema(cls))

    def payload(self, msg: Any) -> dict:
        d = {f: getattr(msg, f) for f in self.fields}
        for f in self.str_fields:
            v = d[f]
            if isinstance(v, (bytes, bytearray)):
                d[f] = bytes(v).decode("utf-8", "backslashreplace").rstrip("\x00")
        for f in self.array_fields:  # uint8_t[] given as bytes when the sender built the message
            v = d[f]
            if not isinstance(v, list):
                d[f] = list(v)
        return d


def mavlink_type(cls: type) -> MavlinkType | None:
    """The :class:`MavlinkType` of a pymavlink message class; None for messages that have no
    definition (``MAVLink_unknown`` of an id outside the dialect, ``MAVLink_bad_data``)."""
    if cls.__name__ in ("MAVLink_unknown", "MAVLink_bad_data") or not getattr(cls, "msgname", ""):
        return None
    if not hasattr(cls, "fieldtypes") or not hasattr(cls, "ordered_fieldnames"):
        return None
    return MavlinkType(cls)


def mavlink_schema(cls: type) -> dict:
    """JSON Schema of one pymavlink message class, from its field definitions."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # wire order, not fieldnames order
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    enums = getattr(cls, "fieldenums_by_name", {}) or {}
    displays = getattr(cls, "fielddisplays_by_name", {}) or {}
    props: dict[str, dict] = {}
    for f in cls.fieldnames:
        t = _base_type(types[f])
        n = int(lengths.get(f, 0))
        desc = f"{t}[{n}]" if n else t
        if f in units:
            desc += f"; units: {units[f]}"
        if f in enums:
            desc += f"; enum: {enums[f]}"
        if displays.get(f) == "bitmask":
            desc += " (bitmask)"
        if t == "char":
            prop: dict = {"type": "string", "maxLength": max(n, 1)}
        else:
            if t in ("float", "double"):
                item: dict = {"type": "number"}
                desc += "; null = NaN"
            else:
                lo, hi = _INT_RANGE.get(t, (None, None))
                item = {"type": "integer"}
                if lo is not None:
                    item.update(minimum=lo, maximum=hi)
            prop = item if n == 0 else {"type": "array", "items": item, "minItems": n, "maxItems": n}
        prop["description"] = desc
        props[f] = prop
    props["_seq"] = dict(_SEQ)
    props["_dir"] = {"type": "string", "enum": ["out", "in"],
                     "description": "'out' = sent by the vehicle/simulator, 'in' = received"}
    dialect = cls.__module__.rsplit(".", 1)[-1]
    return {
        "$schema": JSON_SCHEMA_DRAFT,
        "title": f"mavlink.{dialect}.{cls.msgname}",
        "description": f"MAVLink message {cls.msgname} (id {cls.id}, dialect {dialect}), decoded by "
                       "pymavlink.",
        "type": "object",
        "properties": props,
        "required": list(cls.fieldnames) + ["_seq", "_dir"],
    }


def schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()
