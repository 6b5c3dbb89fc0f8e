"""The contract checked against an independent JSON Schema validator (python-jsonschema's
Draft 2020-12), and its two decoding paths against each other.

- Every schema is a valid Draft 2020-12 schema; every message encoded, and every message
  a simulated trial records (read back with the official MCAP reader and checked against
  the schema registered in the file), validates.
- ``decode`` accepts exactly what the schema accepts, on hypothesis samples of payloads,
  except for the contract's deliberate stricter rules, which JSON Schema cannot state
  about JSON *text* (:func:`_stricter`): numbers must be finite (``1e400`` parses as inf),
  integers lie within ±2^63 wherever they are written, nesting is at most 8 levels, a
  payload is at most ``MAX_PAYLOAD_BYTES``.
- msgspec's fast path never accepts what the reference path (``loads_json`` + ``validate``)
  refuses, and gives the same message when both accept.
- The structs' msgspec constraints are the schemas' keywords (a drift guard).
"""

import copy
import hashlib
import io
import json
import math
import time

import msgspec
import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from jsonschema import Draft202012Validator
from mcap.reader import make_reader
from mcap.writer import Writer

from auv_excite.middleware import contract as c
from auv_excite.middleware.recording import McapRecorder
from auv_excite.middleware.replay import replay_log
from auv_excite.middleware.trial import TrialSpec, launch_trial
from auv_excite.middleware.zenoh_config import free_tcp_ports, mesh, open_session
from auv_excite.models import build_model
from auv_excite.models.simulation import simulate
from auv_excite.signals.aprbs import random_aprbs
from auv_excite.signals.profiles import profile_from_input, save_profile

VALIDATORS = {kind: Draft202012Validator(c.schema_of(kind)) for kind in c.KINDS}
INT64 = (-(2**63), 2**63 - 1)

NAMES = st.from_regex(r"\A[A-Za-z][A-Za-z0-9_]{0,20}\Z")
FINITE = st.floats(allow_nan=False, allow_infinity=False)
MAPS = st.dictionaries(NAMES, FINITE, max_size=5)
COUNT = st.integers(0, INT64[1])
TIME = st.floats(0, 1e9)
TEXT = st.text(max_size=20)


# --------------------------------------------------------------------------------------
# Schemas and the messages that are sent and recorded


def test_every_schema_is_a_valid_draft_2020_12_schema():
    for kind in c.KINDS:
        Draft202012Validator.check_schema(c.schema_of(kind))
        Draft202012Validator.check_schema(json.loads(c.schema_json(kind)))  # what MCAP holds


MESSAGES = st.one_of(
    st.builds(c.Command, COUNT, COUNT, TEXT.filter(lambda s: len(s) <= 128), TIME, MAPS,
              st.booleans()),
    st.builds(c.Measurement, COUNT, COUNT, st.just(""), COUNT, TIME, st.floats(1e-6, 10.0),
              MAPS, MAPS, st.lists(NAMES, max_size=3), st.integers(-1, INT64[1]), COUNT, COUNT),
    st.builds(c.Truth, COUNT, COUNT, st.just("t"), COUNT, TIME, MAPS, MAPS,
              st.none() | MAPS, st.none() | MAPS),
    st.builds(c.Trial, COUNT, COUNT, st.just("trial-1"), st.sampled_from(c.TRIAL_EVENTS),
              TEXT, TEXT, st.just("sway"), TEXT, st.lists(NAMES, max_size=4),
              st.lists(NAMES, max_size=4), TIME, TIME, TIME, st.floats(1e-3, 1e3), COUNT, TEXT,
              st.dictionaries(TEXT, TEXT | FINITE | st.integers(*INT64) | st.booleans(),
                              max_size=4), TEXT),
    st.builds(c.Estimate, COUNT, COUNT, TEXT.filter(lambda s: len(s) <= 128), st.booleans(),
              TIME, TIME, COUNT,
              st.lists(st.builds(c.ParameterEstimate, NAMES, FINITE,
                                 st.floats(0, 1e9) | st.just(math.inf)), max_size=4),
              st.booleans(), TEXT, st.sampled_from(["live", "replay"])),
    st.builds(c.ErrorReport, COUNT, COUNT, st.just("sim"), st.just("auv/x/cmd"),
              st.sampled_from(["json", "schema"]), TEXT, st.just("AAEC"), COUNT),
)  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(msg=MESSAGES)
def test_every_encoded_message_validates_and_decodes_to_itself(msg):
    data = c.encode(msg)
    VALIDATORS[msg.kind].validate(json.loads(data))
    assert c.decode(msg.kind, data) == msg


def _simulated_trial_log(path):
    """A sway trial recorded without the nodes: the messages each node would send (player:
    trial start, commands, end; simulator: measurements, truth; a refused payload), the
    nominal vehicle under a rudder doublet, then the estimate a replay of that log makes."""
    keys = c.Keys("hydrolab300")
    model, n, dt = build_model("sway"), 200, 0.05
    u = np.zeros((n, 1))
    u[20:80], u[80:140] = np.deg2rad(5), -np.deg2rad(5)
    y = simulate(model, u, dt).y
    z = y + np.random.default_rng(0).normal(0, [2e-5, 4e-5], (n, 2))
    profile = profile_from_input(model, u, dt, name="doublet", design={"criterion": "A"})
    start = c.Trial(0, 1, "sim-t", "start", "doublet", "ab" * 32, "sway", "hydrolab300",
                    ["delta_r"], list(model.parameter_names), dt, n * dt, 0.0, 4.0, n, "",
                    {"criterion": "A", "seed": 3, "robust": True, "beta": 0.5},
                    json.dumps(profile.to_json()))  # fmt: skip
    theta = dict(zip(model.parameter_names, map(float, model.theta_nominal), strict=True))
    with McapRecorder(path, keys) as rec:
        rec.write(keys.trial, c.encode(start), log_time_ns=1, publish_time_ns=1, seq=0)
        for k in range(n):
            cmd = c.Command(k, 2 + k, "sim-t", k * dt, {"delta_r": float(u[k, 0])})
            rec.write(keys.cmd, c.encode(cmd), log_time_ns=2 + k, publish_time_ns=2 + k, seq=k)
            m = c.Measurement(k, 3 + k, "sim-t", k, k * dt, dt,
                              {"v": float(z[k, 0]), "vdot": float(z[k, 1])},
                              {"delta_r": float(u[k, 0])}, [], k, 2 + k, 3 + k)  # fmt: skip
            rec.write(keys.meas, c.encode(m), log_time_ns=3 + k, publish_time_ns=3 + k, seq=k)
            tr = c.Truth(k, 3 + k, "sim-t", k, k * dt, {"v": float(y[k, 0])},
                         {"v": float(y[k, 0]), "vdot": float(y[k, 1])},
                         theta if k == 0 else None,
                         {"v": 2e-5, "vdot": 4e-5} if k == 0 else None)  # fmt: skip
            rec.write(keys.truth, c.encode(tr), log_time_ns=3 + k, publish_time_ns=3 + k, seq=k)
        end = c.Trial(1, 10**6, "sim-t", "end", "doublet", n_commands=n)
        rec.write(keys.trial, c.encode(end), log_time_ns=10**6, publish_time_ns=10**6, seq=1)
        rec.write_refused(keys.cmd, b'{"seq": NaN}', reason="json", detail="NaN", node="sim",
                          log_time_ns=10**6 + 1)  # fmt: skip
    estimate = replay_log(path).estimate
    with McapRecorder(path.with_name("estimate.mcap"), keys) as rec:
        rec.write(keys.estimate, c.encode(estimate), log_time_ns=1, publish_time_ns=1, seq=0)
    return [path, path.with_name("estimate.mcap")]  # fmt: skip


def _recorded(path) -> list[tuple[str, bytes, bytes]]:
    """(schema encoding, schema data, message data) of every JSON message in an MCAP file,
    read with the official reader."""
    with open(path, "rb") as f:
        out = [(s.encoding, s.data, m.data) for s, ch, m in make_reader(f).iter_messages()
               if ch.message_encoding == "json"]  # fmt: skip
    return out


def test_every_message_a_simulated_trial_records_validates_against_its_registered_schema(
    tmp_path,
):
    seen = {}
    for path in _simulated_trial_log(tmp_path / "trial.mcap"):
        for encoding, schema, data in _recorded(path):
            assert encoding == "jsonschema"
            schema = json.loads(schema)
            Draft202012Validator(schema).validate(json.loads(data))
            seen[schema["title"]] = seen.get(schema["title"], 0) + 1
    assert seen == {
        "auv_excite.Trial": 2, "auv_excite.Command": 200, "auv_excite.Measurement": 200,
        "auv_excite.Truth": 200, "auv_excite.ErrorReport": 1, "auv_excite.Estimate": 1,
    }  # fmt: skip


@pytest.mark.realtime
def test_every_message_of_a_real_trial_validates_against_its_registered_schema(tmp_path):
    """``launch_trial``: the three nodes on loopback, 3 s of sway profile at 4x."""
    m = build_model("sway")
    t = np.arange(0.0, 3.0, 0.05)
    u = random_aprbs(t, -np.deg2rad(10), np.deg2rad(10), 0.5, channels=1, rng=3)
    profile = tmp_path / "p.json"
    save_profile(profile_from_input(m, u, 0.05, name="p", design={"criterion": "A"}), profile)
    spec = TrialSpec(profile=profile, out_dir=tmp_path, trial_id="schema-t", rate_factor=4.0,
                     true_params="prior", seed=1, rolling_period=1.0)  # fmt: skip
    launch_trial(spec)
    records = _recorded(tmp_path / "schema-t.mcap")
    titles = set()
    for encoding, schema, data in records:
        assert encoding == "jsonschema"
        schema = json.loads(schema)
        Draft202012Validator(schema).validate(json.loads(data))
        titles.add(schema["title"])
    assert {"auv_excite.Trial", "auv_excite.Command", "auv_excite.Measurement",
            "auv_excite.Truth", "auv_excite.Estimate"} <= titles  # fmt: skip


# --------------------------------------------------------------------------------------
# decode accepts exactly what the schema accepts


def _valid(kind: str) -> dict:
    """A valid document of ``kind`` with every optional field present."""
    base = {"seq": 3, "stamp_ns": 1765970000123456789, "trial_id": "t1"}
    docs = {
        "cmd": {"t": 1.5, "u": {"delta_r": 0.1}, "neutral": False},
        "meas": {"k": 4, "t": 0.2, "dt": 0.05, "y": {"v": 0.01, "vdot": -1e-3},
                 "u_applied": {"delta_r": 0.1}, "clipped": ["delta_r"], "cmd_seq": 2,
                 "cmd_stamp_ns": 5, "cmd_recv_ns": 6},
        "truth": {"k": 4, "t": 0.2, "x": {"v": 0.0}, "y": {"v": 0.0}, "theta": {"Yv": -1.0},
                  "sigma": {"v": 0.1}},
        "trial": {"event": "start", "profile_name": "p", "profile_hash": "ab", "model": "sway",
                  "vehicle": "v", "channels": ["a"], "identified": ["Yv"],
                  "sample_period": 0.05, "duration": 1.0, "lead": 0.25, "rate_factor": 1.0,
                  "n_commands": 20, "reason": "", "design": {"seed": 1, "c": "A", "r": True},
                  "profile": "{}"},
        "estimate": {"final": True, "t_start": 0.0, "t_end": 1.0, "n_samples": 20,
                     "parameters": [{"name": "Yv", "estimate": -1.0, "crlb_std": 0.1},
                                    {"name": "Yr", "estimate": 2.0, "crlb_std": None}],
                     "converged": True, "message": "", "source": "live"},
        "errors": {"node": "n", "key": "k", "reason": "json", "detail": "d",
                   "payload_b64": "", "payload_len": 0},
    }  # fmt: skip
    doc = {**base, **docs[kind]}
    if kind == "errors":
        del doc["trial_id"]
    return doc


def _paths(doc, prefix=()):
    """Every path (dict keys and list indices) to a value in ``doc``."""
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, (*prefix, i))


def _containers(doc, prefix=()):
    """Every path to an object in ``doc``."""
    if isinstance(doc, dict):
        yield prefix
        for k, v in doc.items():
            yield from _containers(v, (*prefix, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _containers(v, (*prefix, i))


def _at(doc, path):
    for p in path:
        doc = doc[p]
    return doc


MARK = "__RAW__"

#: JSON number texts: integers of any length, fractions, exponents, integral floats.
NUMBER_TEXT = st.from_regex(r"\A-?(0|[1-9][0-9]{0,24})(\.[0-9]{1,20})?([eE][+-]?[0-9]{1,3})?\Z")

VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=False)
    | st.text(max_size=6) | NAMES | st.sampled_from(["a\n", "1a", "", "x" * 65, "live", "end"])
    | st.integers(0, 2**64).map(float),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(NAMES | st.text(max_size=4),
                                                                inner, max_size=3),
    max_leaves=6,
)  # fmt: skip

RAW = (NUMBER_TEXT | st.sampled_from(["1e400", "-1e400", "NaN", "Infinity", "1e-400", "-0",
                                      "-0.0", "9223372036854775807", "9223372036854775808",
                                      "-9223372036854775808", "-9223372036854775809",
                                      '"\\ud800"', '"\\u00e9"', "[[[[[[[[[[1]]]]]]]]]]",
                                      "1.0e0", "10000000000000000000000.0"]))  # fmt: skip


@st.composite
def payloads(draw):
    """A kind and a payload: a valid document with one to three edits (a value replaced by
    a JSON value or a raw number text, a field removed, a field added), then serialised."""
    kind = draw(st.sampled_from(c.KINDS))
    doc = _valid(kind)
    raws = []
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(["value", "raw", "remove", "add"]))
        if op in ("value", "raw"):
            path = draw(st.sampled_from(list(_paths(doc))))
            if not path:
                continue
            value = draw(VALUES) if op == "value" else f"{MARK}{len(raws)}"
            if op == "raw":
                raws.append(draw(RAW))
            _at(doc, path[:-1])[path[-1]] = value
        else:
            path = draw(st.sampled_from(list(_containers(doc))))
            target = _at(doc, path)
            if op == "remove" and target:
                del target[draw(st.sampled_from(sorted(target)))]
            elif op == "add":
                target[draw(NAMES | st.sampled_from(["seq", "extra", "1a"]))] = draw(VALUES)
    text = json.dumps(doc)
    for i, raw in enumerate(raws):
        text = text.replace(json.dumps(f"{MARK}{i}"), raw)
    return kind, text.encode()


def _python_json(payload: bytes):
    """The document as Python's reader sees it, NaN/Infinity refused (they are not JSON);
    None where the text is not JSON."""

    def refuse(name):
        raise ValueError(name)

    try:
        return True, json.loads(payload.decode("utf-8"), parse_constant=refuse)
    except (ValueError, RecursionError):
        return False, None


def _stricter(doc, payload: bytes) -> set[str]:
    """The deliberate rules beyond JSON Schema the document breaks (empty if none)."""
    if len(payload) > c.MAX_PAYLOAD_BYTES:
        return {"size"}
    broken = set()
    stack = [(doc, 0)]
    while stack:
        node, depth = stack.pop()
        if isinstance(node, (dict, list)):
            if depth + 1 > 8:
                broken.add("depth")
                continue
            stack.extend((v, depth + 1) for v in (node.values() if isinstance(node, dict)
                                                   else node))  # fmt: skip
        elif isinstance(node, float) and not math.isfinite(node):
            broken.add("finite")
        elif isinstance(node, int) and not isinstance(node, bool):
            if not INT64[0] <= node <= INT64[1]:
                broken.add("int64")
    return broken


def _outcome(fn, kind, payload):
    try:
        return fn(kind, payload), None
    except c.ContractError as exc:
        return None, exc.kind


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=payloads())
def test_decode_accepts_exactly_what_the_schema_accepts_but_for_the_stricter_rules(case):
    kind, payload = case
    msg, refused = _outcome(c.decode, kind, payload)
    parsed, doc = _python_json(payload)
    if not parsed:  # not JSON; "schema" where a number rule fires first as it is read
        assert refused in {"utf8", "json", "schema"}, (payload, refused)
        return
    rules = _stricter(doc, payload)
    schema_ok = VALIDATORS[kind].is_valid(doc)
    if not rules:
        assert (refused is None) == schema_ok, (payload, refused, schema_ok)
    else:  # refused by one of them, whichever the decoder meets first
        kinds = {{"size": "size", "depth": "json"}.get(r, "schema") for r in rules}
        assert refused in kinds, (payload, rules, refused)
    if msg is not None:
        assert c.decode(kind, c.encode(msg)) == msg


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=payloads())
def test_the_fast_path_accepts_nothing_the_reference_path_refuses_and_agrees_on_values(case):
    kind, payload = case
    try:
        fast = c._DECODERS[kind].decode(payload)
    except (msgspec.DecodeError, msgspec.ValidationError):
        fast = None
    if fast is not None and not c._names_match(fast):
        fast = None
    ref, refused = _outcome(c._decode_reference, kind, payload)
    if fast is not None:
        assert refused is None, (payload, refused)
        assert fast == ref and type(fast) is type(ref)
        assert c.encode(fast) == c.encode(ref)
    assert _outcome(c.decode, kind, payload) == (ref, refused)


@settings(max_examples=500, deadline=None)
@given(text=NUMBER_TEXT, kind=st.sampled_from(["cmd", "meas"]))
def test_both_paths_read_any_number_text_to_the_same_float(text, kind):
    doc = _valid(kind)
    field = "u" if kind == "cmd" else "y"
    doc[field] = {"a": MARK}
    payload = json.dumps(doc).replace(json.dumps(MARK), text).encode()
    assert _outcome(c.decode, kind, payload) == _outcome(c._decode_reference, kind, payload)


def test_payloads_at_the_edges_of_the_fast_path():
    """Each of these goes to the reference path, which decides."""
    cmd = '{"seq":%s,"stamp_ns":0,"trial_id":"","t":%s,"u":{"a":%s}}'
    accepted = [("1.0", "0", "0"), ("0", "1e30", "0"), ("0", "0", "-1e300"),
                ("0", "0", "9223372036854775807"), ("0", "0", "-9223372036854775808"),
                ("9007199254740992.0", "0", "0")]  # fmt: skip
    for args in accepted:
        c.decode("cmd", (cmd % args).encode())
    refused = [("1.5", "0", "0"), ("0", "1e400", "0"), ("0", "0", "9223372036854775808"),
               ("0", "0", "1" + "0" * 30), ("9223372036854775808", "0", "0"),
               ("9223372036854775807.0", "0", "0")]  # fmt: skip
    for args in refused:
        with pytest.raises(c.ContractError) as err:
            c.decode("cmd", (cmd % args).encode())
        assert err.value.kind == "schema"
    assert c.decode("cmd", (cmd % ("0", "0", "1e30")).encode()).u == {"a": 1e30}
    # a lone surrogate escape is JSON: msgspec refuses it, the reference path reads it
    lone = c.decode("cmd", '{"seq":0,"stamp_ns":0,"trial_id":"\\ud800","t":0,"u":{}}')
    assert lone.trial_id == "\ud800"


# --------------------------------------------------------------------------------------
# The structs mirror the schemas


def _keywords(t) -> dict:
    """The JSON Schema keywords a msgspec type stands for (the contract's subset)."""
    i = msgspec.inspect
    if isinstance(t, i.BoolType):
        return {"type": "boolean"}
    if isinstance(t, (i.IntType, i.FloatType)):
        out = {"type": "integer" if isinstance(t, i.IntType) else "number"}
        if (t.ge, t.le) == INT64:  # the int64 rule beyond the schema (design values)
            return out
        if t.ge is not None:
            out["minimum"] = t.ge
        if t.le is not None:
            out["maximum"] = t.le
        # the fast path's bound, outside the schema (see contract._FAST_FLOAT)
        assert t.gt in (None, -c._FAST_FLOAT) and t.lt in (None, c._FAST_FLOAT)
        return out
    if isinstance(t, i.StrType):
        out = {"type": "string"}
        for attr, kw in (("min_length", "minLength"), ("max_length", "maxLength"),
                         ("pattern", "pattern")):  # fmt: skip
            if getattr(t, attr) is not None:
                out[kw] = getattr(t, attr)
        return out
    if isinstance(t, i.LiteralType):
        return {"type": "string", "enum": sorted(t.values)}  # msgspec keeps them sorted
    if isinstance(t, i.ListType):
        out = {"type": "array", "items": _keywords(t.item_type)}
        if t.max_length is not None:
            out["maxItems"] = t.max_length
        return out
    if isinstance(t, i.DictType):
        out = {"type": "object", "additionalProperties": _keywords(t.value_type)}
        if _keywords(t.key_type) != {"type": "string"}:
            out["propertyNames"] = _keywords(t.key_type)
        if t.max_length is not None:
            out["maxProperties"] = t.max_length
        return out
    if isinstance(t, i.UnionType):
        parts = [_keywords(a) for a in t.types if not isinstance(a, i.NoneType)]
        names = [p.pop("type") for p in parts]
        names = [n for n in ("string", "number", "integer", "boolean")
                 if n in names and not (n == "integer" and "number" in names)]  # fmt: skip
        merged = {k: v for p in parts for k, v in p.items()}
        nullable = any(isinstance(a, i.NoneType) for a in t.types)
        return {"type": names + ["null"] if nullable else names, **merged}
    if isinstance(t, i.StructType):
        assert t.forbid_unknown_fields
        props = {f.encode_name: _keywords(f.type) for f in t.fields}
        for name in getattr(t.cls, "_named", ()):  # names matched after the decoder
            if name in ("parameters", "nuisances"):
                props[name]["items"]["properties"]["name"]["pattern"] = c._NAME
            elif props[name]["type"] == "object":
                props[name]["propertyNames"] = {"type": "string", "pattern": c._NAME}
            else:
                props[name]["items"]["pattern"] = c._NAME
        return {
            "type": "object",
            "properties": props,
            "required": [f.encode_name for f in t.fields if f.required],
            "additionalProperties": False,
        }
    raise AssertionError(f"type {t} is not one the contract uses")


def _strip(schema):
    """The schema without its annotations (title, description, $schema), enums sorted."""
    if isinstance(schema, dict):
        return {k: sorted(v) if k == "enum" else _strip(v) for k, v in schema.items()
                if k not in ("title", "description", "$schema")}  # fmt: skip
    if isinstance(schema, list):
        return [_strip(v) for v in schema]
    return schema


@pytest.mark.parametrize("kind", c.KINDS)
def test_the_structs_constraints_are_the_schemas_keywords(kind):
    got = _keywords(msgspec.inspect.type_info(c.MESSAGE_TYPES[kind]))
    want = _strip(c.schema_of(kind))
    # the JSON Schema of a single type is a string, of several a list
    for prop in got["properties"].values():
        if isinstance(prop["type"], list) and len(prop["type"]) == 1:
            prop["type"] = prop["type"][0]
    assert got == want


# --------------------------------------------------------------------------------------
# Zenoh encodings and QoS


def test_encodings_name_the_kind_and_schema_version_as_zenoh_writes_them():
    for kind in c.KINDS:
        want = zenoh.Encoding.APPLICATION_JSON.with_schema(f"auv-excite.{kind}/1")
        assert c.ENCODINGS[kind] == str(want)
        assert c.publisher_options(kind)["encoding"] == want
    with pytest.raises(c.ContractError) as err:
        c.publisher_options("bogus")
    assert err.value.kind == "key"


def test_publisher_options_are_accepted_by_a_real_session_and_reach_the_subscriber():
    """Two peers on 127.0.0.1, multicast scouting off: each kind published with its options
    arrives with its encoding; commands express at INTERACTIVE_HIGH, trial messages at
    DATA_HIGH, data at Zenoh's defaults."""
    keys = c.Keys("schemabot")
    z_pub, z_sub = mesh(free_tcp_ports(2))
    with open_session(z_pub) as pub_session, open_session(z_sub) as sub_session:
        sub = sub_session.declare_subscriber(keys.all)
        pubs = {kind: pub_session.declare_publisher(keys.key(kind), **c.publisher_options(kind))
                for kind in c.KINDS}  # fmt: skip
        for kind, pub in pubs.items():
            assert pub.encoding == c.ENCODINGS[kind]
            want = {"cmd": zenoh.Priority.INTERACTIVE_HIGH, "trial": zenoh.Priority.DATA_HIGH}
            want = want.get(kind, zenoh.Priority.DEFAULT)
            assert pub.priority == want
        got: dict[str, zenoh.Sample] = {}
        deadline = time.monotonic() + 10
        while len(got) < len(c.KINDS) and time.monotonic() < deadline:
            for kind, pub in pubs.items():
                if kind not in got:
                    pub.put(b"{}")
            time.sleep(0.05)
            while (sample := sub.try_recv()) is not None:
                got.setdefault(keys.kind_of(str(sample.key_expr)), sample)
        assert set(got) == set(c.KINDS)
        for kind, sample in got.items():
            assert str(sample.encoding) == c.ENCODINGS[kind]
            assert sample.express is (kind == "cmd")
            assert sample.priority == pubs[kind].priority


# --------------------------------------------------------------------------------------
# What earlier logs hold: the bytes of the dataclass contract (commit 'contract: msgspec
# structs' replaced it), taken from its encode and schema_json

#: SHA-256 (first 16 hex digits) of ``schema_json(kind)`` as the dataclass contract wrote it.
SCHEMA_SHA256 = {
    "cmd": "acc767154808aea1", "meas": "ff0e983aaf792685", "truth": "0aa40831fda3747e",
    "trial": "cc35eacbe4182c5d", "estimate": "4593b72d82067900", "errors": "6589446e420e48e9",
}  # fmt: skip

GOLDEN = [
    (c.Command(0, 1765970000123456789, "trial-\u00e9", 1e-05,
               {"delta_r": -0.1745329251994, "X_prop": 1e16}, True),
     rb'{"seq":0,"stamp_ns":1765970000123456789,"trial_id":"trial-\u00e9","t":1e-05,'
     rb'"u":{"delta_r":-0.1745329251994,"X_prop":1e+16},"neutral":true}'),
    (c.Measurement(2**63 - 1, 5, "", 4, 61.7, 0.05, {"v": 1e300, "vdot": -0.0, "r": 5e-324},
                   {"delta_r": 0.1}, ["delta_r"], -1, 0, 9),
     rb'{"seq":9223372036854775807,"stamp_ns":5,"trial_id":"","k":4,"t":61.7,"dt":0.05,'
     rb'"y":{"v":1e+300,"vdot":-0.0,"r":5e-324},"u_applied":{"delta_r":0.1},'
     rb'"clipped":["delta_r"],"cmd_seq":-1,"cmd_stamp_ns":0,"cmd_recv_ns":9}'),
    (c.Truth(1, 2, "a", 0, 0.0, {"v": 0.1}, {"v": 0.2}),
     rb'{"seq":1,"stamp_ns":2,"trial_id":"a","k":0,"t":0.0,"x":{"v":0.1},"y":{"v":0.2}}'),
    (c.Truth(1, 2, "a", 0, 3, {"v": 0.1}, {"v": 0.2}, {"Yv": -1936.0}, {"v": 1e-3}),
     rb'{"seq":1,"stamp_ns":2,"trial_id":"a","k":0,"t":3,"x":{"v":0.1},"y":{"v":0.2},'
     rb'"theta":{"Yv":-1936.0},"sigma":{"v":0.001}}'),
    (c.Trial(3, 4, "tr", "start", "p\u2014name", "ab", "sway", "hydrolab300", ["delta_r"],
             ["Yv", "Yr"], 0.05, 12.25, 0.25, 4.0, 240, "",
             {"criterion": "A", "seed": 7, "beta": 0.5, "robust": True},
             '{"u": [1, 2]}\n\t"\\'),
     rb'{"seq":3,"stamp_ns":4,"trial_id":"tr","event":"start","profile_name":"p\u2014name",'
     rb'"profile_hash":"ab","model":"sway","vehicle":"hydrolab300","channels":["delta_r"],'
     rb'"identified":["Yv","Yr"],"sample_period":0.05,"duration":12.25,"lead":0.25,'
     rb'"rate_factor":4.0,"n_commands":240,"reason":"",'
     rb'"design":{"criterion":"A","seed":7,"beta":0.5,"robust":true},'
     rb'"profile":"{\"u\": [1, 2]}\n\t\"\\"}'),
    (c.Estimate(5, 6, "tr", True, 0.0, 60.0, 1200,
                [c.ParameterEstimate("Yv", -1.0, math.inf), c.ParameterEstimate("Yr", 2.5, 0.125)],
                False, "ok \U0001F600", "replay"),
     rb'{"seq":5,"stamp_ns":6,"trial_id":"tr","final":true,"t_start":0.0,"t_end":60.0,'
     rb'"n_samples":1200,"parameters":[{"name":"Yv","estimate":-1.0,"crlb_std":null},'
     rb'{"name":"Yr","estimate":2.5,"crlb_std":0.125}],"converged":false,'
     rb'"message":"ok \ud83d\ude00","source":"replay"}'),
    (c.ErrorReport(7, 8, "identifier", "auv/x/cmd", "json", "bad\x00", "AAEC/w==", 4),
     rb'{"seq":7,"stamp_ns":8,"node":"identifier","key":"auv/x/cmd","reason":"json",'
     rb'"detail":"bad\u0000","payload_b64":"AAEC/w==","payload_len":4}'),
]  # fmt: skip


def _as_earlier(kind: str) -> bytes:
    """``schema_json(kind)`` without what came after the dataclass contract: the estimate's
    optional ``nuisances`` and the name pattern's ``(?!\\n)`` (which refuses a name ending
    in a newline as ECMA-262 does)."""
    schema = copy.deepcopy(c.schema_of(kind))  # schema_of gives the registered dict itself
    schema["properties"].pop("nuisances", None)
    return json.dumps(schema, sort_keys=True).encode().replace(b"(?!\\\\n)", b"")


def test_the_schemas_mcap_registers_are_those_earlier_logs_hold():
    """But for additions that every earlier message still satisfies (``_as_earlier``)."""
    old = {kind: hashlib.sha256(_as_earlier(kind)).hexdigest()[:16] for kind in c.KINDS}
    assert old == SCHEMA_SHA256
    assert "nuisances" not in c.schema_of("estimate")["required"]
    assert b"(?!\\\\n)$" in c.schema_json("meas")


@pytest.mark.parametrize(("msg", "payload"), GOLDEN, ids=[m.kind for m, _ in GOLDEN])
def test_encode_writes_the_bytes_the_dataclass_contract_wrote_and_decode_reads_them(msg, payload):
    assert c.encode(msg) == payload
    assert c.decode(msg.kind, payload) == msg


def test_round_trip_through_an_mcap_in_memory():
    """A measurement written to an in-memory MCAP and read with the official reader is the
    bytes encode gave."""
    m = c.Measurement(1, 2, "t", 3, 0.15, 0.05, {"v": 0.1}, {"delta_r": -0.2}, ["delta_r"])
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema("auv_excite.Measurement", "jsonschema", c.schema_json("meas"))
    cid = w.register_channel("auv/x/meas", "json", sid)
    w.add_message(cid, log_time=1, data=c.encode(m), publish_time=1)
    w.finish()
    buf.seek(0)
    ((_, _, rec),) = make_reader(buf).iter_messages()
    assert rec.data == c.encode(m) and c.decode("meas", rec.data) == m
