"""Repro cases: one failing (or once-failing) example of a theorem, as a small JSON file.

A repro file pins everything a property needs to run the same computation again: the tree
topology (:mod:`trail.topology`), the triangles, the per-slot box slack, the width N, the stack
size k, the rays (origins, directions, tmin, tmax), the name of the property
(:data:`properties.theorems.REPLAYABLE`), and, for the reader, the two traversals that disagreed
with their answers at the time, the culling variant involved, the failure message and a free
text note. :func:`load` rebuilds the BVH with :func:`trail.topology.from_topology` (boxes are a
pure function of topology, triangles and slack, so the rebuilt BVH is bit-identical to the one
that failed); :func:`replay` re-runs the property and shows what differs.

Why raw bits for floats
-----------------------
Every float array is stored as the hex of its raw IEEE-754 bits (big-endian, one 8-digit word
per float32, 16 digits per float64), e.g. ``"3f800000 bf000000 7fc00000"``. The bugs this
harness hunts live in the last bit: a ray that grazes an edge, a triangle on a box face, t one
ulp apart between two compiled programs. Decimal text round-trips only with care, and
``float.hex()`` cannot hold what the rays here contain on purpose: NaNs with their sign and
payload (``float.hex`` prints every NaN as ``nan``), and it widens float32 to float64 on the
way, so a reader must know to narrow it back. Raw bits have none of these problems: the replay
is the same computation, bit for bit, by construction. For people, each (small) array also
carries a ``"text"`` field with the shortest decimal that round-trips (``nan``/``inf`` spelled
out); it is informative only, and :func:`load` refuses a file whose text and bits disagree
(someone edited one and not the other) rather than guess which was meant. A hand-written repro
may omit ``"bits"``; then ``"text"`` is parsed.

Format (version 2)
------------------
::

    {"format": "trail-repro", "version": 2,
     "property": "closest_hit_bit_identical",      # a key of REPLAYABLE
     "impl": "properties.reference:traversal",      # the implementation checked (null: trail's)
     "note": "free text", "expect": "pass",
     "origin": {"found_with": "...", "signature": "...", "created": "..."},
     "case": {"width": 4, "k": 0, "shape": "...", "geometry": "...",
              "tree": [{"leaf": [0]}, [null, {"leaf": [1, 2]}, ...], ...],   # slots: null, node, leaf
              "triangles": ARRAY, "slack": ARRAY,                             # slack 0-d or [S, 2, 3]
              "rays": {"origins": ARRAY, "directions": ARRAY, "tmin": ARRAY, "tmax": ARRAY,
                       "kinds": ["vertex/outside/aimed/open", ...]}},
     "cull": "none",                                # culling variant of the failing traversal
     "error": "the assertion message at save time (trimmed)",
     "answers": [{"label": "...", "call": {"algorithm": "restart", "k": 0, "cull": "none",
                  "query": "closest"}, "t": ARRAY, "prim": ARRAY, "u": ARRAY, "v": ARRAY,
                  "n_hits": ARRAY, "n_leaves": ARRAY, "leaves": [[...], ...],
                  "stats": {"steps": ARRAY, ...}}, {...the other one...}]}

    ARRAY = {"dtype": "float32", "shape": [2, 3], "bits": "3f800000 ...", "text": "1 ..."}
          | {"dtype": "int32", "shape": [2], "values": [1, -1]}

Readers refuse a newer ``version`` with a clear message; every later version will keep reading
older files (upgrading them in :func:`read`), so the corpus never has to be rewritten.
Version 2 added ``"impl"``: the ``MODULE:NAME`` of the :class:`properties.Traversal` the
property was checked against (absent or null: trail's own kernels, all that version 1 knew);
:func:`replay` runs the case against it again. An answer's ``call`` then carries the same
``impl``, and fields the implementation did not report (u, v, steps, ...) are left out.

Planted faults and the corpus
-----------------------------
A repro file holds a *case*, never a traversal: :func:`replay` always runs the property
against whatever ``properties.harness.trace`` (or the recorded implementation) is at that
moment, which in normal use is the real library. A failure found with a deliberately planted fault (a monkeypatched traversal in a
test, see ``tests/test_fuzz.py``) can still be saved: record how it was found in
``found_with``; the file then fails only while the fault is planted and passes against the
real traversal. That is exactly what a regression seed must do, so ``fuzz/corpus/`` holds only
cases that pass against the real traversal and must pass forever (``expect: "pass"``); the
test suite replays every one of them. Real failures found by a campaign go to ``fuzz/found/``
first, and move to the corpus once the bug is fixed.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import pathlib
import traceback
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

FORMAT = "trail-repro"
VERSION = 2
TEXT_LIMIT = 4096  # arrays with more elements carry no "text" mirror (bunny-sized repros)
ERROR_LIMIT = 4000  # characters of the failure message kept in the file

__all__ = ["FORMAT", "VERSION", "Call", "Capture", "Record", "capture", "decode_array",
           "encode_array", "failure_signature", "load", "read", "replay", "save"]


# --------------------------------------------------------------------------------- arrays

def encode_array(a) -> dict:
    """An array as JSON: floats as hex of their raw bits (plus a readable ``text``), integers
    and booleans as plain values. A 0-d array is stored with ``shape: []``."""
    a = np.asarray(a)
    out = {"dtype": a.dtype.name, "shape": list(a.shape)}
    if a.dtype.kind == "f":
        be = np.ascontiguousarray(a, dtype=a.dtype.newbyteorder(">"))
        h = be.tobytes().hex()
        w = 2 * a.dtype.itemsize
        out["bits"] = " ".join(h[i:i + w] for i in range(0, len(h), w))
        if a.size <= TEXT_LIMIT:
            out["text"] = " ".join(str(x) for x in a.ravel())
    elif a.dtype.kind in "iub":
        out["values"] = a.ravel().tolist()
    else:
        raise TypeError(f"cannot store an array of dtype {a.dtype} in a repro file")
    return out


def decode_array(d: Mapping, *, where: str = "array") -> np.ndarray:
    """The array of :func:`encode_array`, bit for bit. Raises ValueError (naming ``where``)
    when ``bits`` and ``text`` disagree or the element count does not match the shape."""
    dtype = np.dtype(d["dtype"])
    shape = tuple(d["shape"])
    n = int(np.prod(shape, dtype=np.int64))
    if dtype.kind == "f":
        text = d.get("text")
        if "bits" in d:
            words = d["bits"].split()
            if len(words) != n:
                raise ValueError(f"{where}: {len(words)} values in 'bits' for shape {list(shape)}")
            raw = bytes.fromhex("".join(words))
            a = np.frombuffer(raw, dtype=dtype.newbyteorder(">")).astype(dtype)
            if text is not None:
                t = np.array([float(x) for x in text.split()], np.float64).astype(dtype)
                same = (t == a) | (np.isnan(t) & np.isnan(a))
                if t.size != a.size or not same.all():
                    i = int(np.flatnonzero(~same)[0]) if t.size == a.size else -1
                    raise ValueError(
                        f"{where}: 'text' and 'bits' disagree (element {i}); the bits are the "
                        "value: fix the text, or delete 'bits' to use the text")
        elif text is not None:
            a = np.array([float(x) for x in text.split()], np.float64).astype(dtype)
            if a.size != n:
                raise ValueError(f"{where}: {a.size} values in 'text' for shape {list(shape)}")
        else:
            raise ValueError(f"{where}: a float array needs 'bits' or 'text'")
    else:
        a = np.asarray(d["values"], dtype=dtype)
        if a.size != n:
            raise ValueError(f"{where}: {a.size} values for shape {list(shape)}")
    return a.reshape(shape).copy()


# --------------------------------------------------------------------------------- trees

def _tree_to_json(node):
    out = []
    for slot in node:
        if slot is None:
            out.append(None)
        elif isinstance(slot, list):
            out.append(_tree_to_json(slot))
        else:
            out.append({"leaf": [int(x) for x in slot]})
    return out


def _tree_from_json(node):
    out = []
    for slot in node:
        if slot is None:
            out.append(None)
        elif isinstance(slot, list):
            out.append(_tree_from_json(slot))
        elif isinstance(slot, dict) and "leaf" in slot:
            out.append(tuple(int(x) for x in slot["leaf"]))
        else:
            raise ValueError(f"tree slot {slot!r}: expected null, a node list or {{'leaf': [...]}}")
    return out


# --------------------------------------------------------------------------------- capture

@dataclasses.dataclass(frozen=True)
class Call:
    """One traversal a property ran: the keyword arguments of :func:`properties.harness.trace`
    besides the BVH, the rays and their interval (which come from the case)."""

    algorithm: str
    k: int = 0
    cull: str = "none"
    query: str = "closest"
    width: Optional[int] = None
    intersector: str = "watertight"
    impl: Optional[str] = None  # MODULE:NAME of a properties.Traversal; None: trail's kernels

    @classmethod
    def of(cls, kw: Mapping) -> "Call":
        w = kw.get("width")
        return cls(algorithm=kw["algorithm"], k=int(kw.get("k", 0)), cull=kw.get("cull", "none"),
                   query=kw.get("query", "closest"), width=None if w is None else int(w),
                   intersector=kw.get("intersector", "watertight"))

    def kwargs(self) -> dict:
        kw = dict(algorithm=self.algorithm, k=self.k, cull=self.cull, query=self.query,
                  intersector=self.intersector)
        if self.width is not None:
            kw["width"] = self.width
        return kw

    @property
    def label(self) -> str:
        if self.impl is not None:
            return f"{self.impl.split(':')[-1]} {dataclasses.replace(self, impl=None).label}"
        if self.algorithm == "brute":
            return "brute force"
        name = {"full": "F", "restart": f"R({self.k})"}.get(self.algorithm, self.algorithm)
        if self.algorithm == "full" and self.cull == "distance":
            name = "F+cull"
        elif self.algorithm == "restart":
            name += f" cull={self.cull}"
        if self.query != "closest":
            name += f" {self.query}-hit" if self.query == "any" else f" {self.query}-hits"
        return name

    def run(self, case):
        from properties import harness, protocol

        if self.impl is not None:
            return protocol.run(_implementation(self.impl), protocol.arrays_of(case),
                                protocol.rays_of(case), k=None if self.algorithm == "full" else self.k,
                                cull=self.cull, query=self.query)
        return harness.trace(case.bvh, case.origins, case.directions, tmin=case.tmin,
                             tmax=case.tmax, **self.kwargs())


_LOADED: dict = {}


def _implementation(spec: Optional[str]):
    """The implementation ``spec`` names (loaded once per process); None for trail's own."""
    if spec is None:
        return None
    if spec not in _LOADED:
        from properties import protocol

        _LOADED[spec] = protocol.load(spec)
    return _LOADED[spec]


def _spec(impl) -> Optional[str]:
    """``impl`` as MODULE:NAME (a string is taken as it is; None: trail's own kernels)."""
    if impl is None or isinstance(impl, str):
        return impl
    from properties import harness, protocol

    if impl is harness.TRAIL:
        return None
    spec = protocol.spec_of(impl)
    if spec is None:
        raise ValueError(f"{type(impl).__name__}: no MODULE:NAME reloads this implementation; "
                         "define it at module level (or as a class that takes no arguments)")
    return spec


@dataclasses.dataclass
class Capture:
    """What :func:`capture` saw: the property's exception (None if it held), and every
    traversal it ran, in order."""

    property: str
    error: Optional[BaseException]
    calls: list  # [(Call, harness.Result)]

    @property
    def signature(self) -> Optional[str]:
        return None if self.error is None else failure_signature(self.error)

    def disagreeing(self) -> list:
        """The two traversals that disagree: the last one the property ran (after which it
        failed) and the first earlier one whose answers differ from it (hits first, then
        visited leaves, hit counts, step statistics). One entry if the property ran only one."""
        if not self.calls:
            return []
        last = self.calls[-1]
        earlier = self.calls[:-1]
        for how in (_hits_differ, _leaves_differ, _counts_differ, _stats_differ):
            for c in earlier:
                if how(c[1], last[1]):
                    return [c, last]
        return ([earlier[0]] if earlier else []) + [last]


def _same(x, y):
    if x is None or y is None:
        return np.asarray(x is None and y is None)
    x, y = np.asarray(x), np.asarray(y)
    if x.dtype.kind == "f":
        return (x == y) | (np.isnan(x) & np.isnan(y))
    return x == y


def _hits_differ(a, b):
    from properties import reported as P

    return bool(P.hit_differs(P.runs_of(a), P.runs_of(b), bits=False).any())


def _leaves_differ(a, b):
    return not (_same(a.n_leaves, b.n_leaves).all() and _same(a.leaves, b.leaves).all())


def _counts_differ(a, b):
    from properties import reported as P

    return bool(P.count_differs(P.runs_of(a), P.runs_of(b)).any())


def _stats_differ(a, b):
    return not all(_same(x, y).all() for x, y in zip(a.stats, b.stats) if x is not None and y is not None)


def failure_signature(exc: BaseException) -> str:
    """How a failure is told apart from others, as Hypothesis does: exception type and the
    innermost frame of the raising code inside ``properties/`` (else the innermost frame)."""
    tb = traceback.extract_tb(exc.__traceback__)
    inside = [f for f in tb if "/properties/" in f.filename.replace("\\", "/")]
    frames = inside or list(tb)
    if not frames:
        return type(exc).__name__
    f = frames[-1]
    return f"{type(exc).__name__} at {pathlib.Path(f.filename).name}:{f.lineno} in {f.name}"


def capture(case, property: str, impl=None) -> Capture:
    """Run the theorem ``property`` on ``case``, recording every traversal it runs through
    ``properties.harness.trace`` (whatever that is now: the real traversal, or a planted fault)
    and, for an implementation ``impl`` (an object or its MODULE:NAME), every call of it."""
    from properties.theorems import REPLAYABLE
    from properties import harness, protocol

    if property not in REPLAYABLE:
        raise ValueError(f"property={property!r} is not one of {sorted(REPLAYABLE)}")
    spec = _spec(impl)
    impl = _implementation(impl) if isinstance(impl, str) else impl
    if spec is None:
        impl = None
    calls = []
    inner, inner_run = harness.trace, protocol.run

    def recording(bvh, origins, directions, **kw):
        r = inner(bvh, origins, directions, **kw)
        calls.append((Call.of(kw), r))
        return r

    def recording_run(im, bvh, rays, *, k, cull="none", query="closest"):
        r = inner_run(im, bvh, rays, k=k, cull=cull, query=query)
        if im is impl:
            calls.append((Call(algorithm="full" if k is None else "restart", k=0 if k is None else int(k),
                               cull=cull, query=query, width=int(bvh.width), impl=spec), r))
        return r

    harness.trace = recording
    protocol.run = recording_run
    error = None
    try:
        REPLAYABLE[property](case) if impl is None else REPLAYABLE[property](case, impl=impl)
    except Exception as e:  # the property's verdict, not ours to judge here
        error = e
    finally:
        harness.trace = inner
        protocol.run = inner_run
    return Capture(property, error, calls)


# --------------------------------------------------------------------------------- records

@dataclasses.dataclass
class Record:
    """A repro file, decoded: the case, the property, the stored answers and the rest."""

    case: Any  # properties.strategies.Case
    property: str
    answers: list  # [(Call, dict of numpy arrays)]
    cull: Optional[str]
    error: Optional[str]
    note: str
    expect: str
    origin: dict
    version: int
    path: Optional[pathlib.Path] = None
    impl: Optional[str] = None  # MODULE:NAME of the implementation checked; None: trail's


def _result_json(call: Call, r) -> dict:
    n = np.asarray(r.n_leaves)
    leaves = np.asarray(r.leaves)
    call_d = dataclasses.asdict(call)
    if call.impl is None:
        del call_d["impl"]  # what version 1 wrote
    out = {"label": call.label, "call": call_d,
           "t": encode_array(r.t), "prim": encode_array(np.asarray(r.prim, np.int32))}
    for f in ("u", "v"):
        if getattr(r, f) is not None:
            out[f] = encode_array(getattr(r, f))
    if r.n_hits is not None:
        out["n_hits"] = encode_array(np.asarray(r.n_hits, np.int32))
    out["n_leaves"] = encode_array(np.asarray(n, np.int32))
    out["leaves"] = [leaves[i, :min(int(n[i]), leaves.shape[1])].tolist() for i in range(len(n))]
    out["stats"] = {f: encode_array(np.asarray(getattr(r.stats, f))) for f in r.stats._fields
                    if getattr(r.stats, f) is not None}
    return out


def _result_from_json(d: Mapping) -> tuple:
    call = Call(**d["call"])
    res = {f: decode_array(d[f], where=f"answer {d.get('label')} {f}") if f in d else None
           for f in ("t", "prim", "u", "v", "n_hits", "n_leaves")}
    res["leaves"] = [list(x) for x in d["leaves"]]
    res["stats"] = {f: decode_array(v, where=f"answer stats {f}") for f, v in d["stats"].items()}
    return call, res


def _answers_list(answers) -> tuple:
    """(list of (Call, Result), error message or None) from a Capture or (call, result) pairs."""
    if answers is None:
        return [], None
    if isinstance(answers, Capture):
        msg = None if answers.error is None else str(answers.error)
        return answers.disagreeing(), msg
    if isinstance(answers, Mapping):
        answers = list(answers.values())
    out = []
    for call, r in answers:
        out.append((call if isinstance(call, Call) else Call.of(call), r))
    return out, None


def save(case, property: str, answers, path, *, note: str = "", found_with: Optional[str] = None,
         error: Optional[str] = None, expect: str = "pass", impl=None) -> pathlib.Path:
    """Write ``case`` as a repro file for the theorem ``property``.

    ``answers``: a :class:`Capture` (its two disagreeing traversals and its message are
    stored), or a sequence / mapping of ``(call, result)`` pairs where ``call`` is a
    :class:`Call` or the keyword dict given to :func:`properties.harness.trace` and ``result`` a
    :class:`properties.harness.Result`; None stores no answers. ``found_with`` says how it was found
    (e.g. a planted fault); ``expect`` is "pass" for a regression seed; ``impl`` the
    implementation the property was checked against (an object or its MODULE:NAME; None:
    trail's own kernels), recorded so that :func:`replay` runs against it. Returns the path."""
    from properties.theorems import REPLAYABLE

    if property not in REPLAYABLE:
        raise ValueError(f"property={property!r} is not one of {sorted(REPLAYABLE)}")
    pairs, msg = _answers_list(answers)
    if error is None:
        error = msg
    if error is not None and len(error) > ERROR_LIMIT:
        error = error[:ERROR_LIMIT] + f"\n... ({len(error) - ERROR_LIMIT} more characters)"
    slack = np.asarray(case.slack, np.float64)
    culls = [c.cull for c, _ in pairs if c.algorithm == "restart" or c.cull != "none"]
    sig = None
    if isinstance(answers, Capture):
        sig = answers.signature
    rec = {
        "format": FORMAT,
        "version": VERSION,
        "property": property,
        "impl": _spec(impl),
        "note": note,
        "expect": expect,
        "origin": {"found_with": found_with, "signature": sig,
                   "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")},
        "case": {
            "width": int(case.width), "k": int(case.k), "shape": str(case.shape),
            "geometry": str(case.geometry),
            "tree": _tree_to_json(case.tree),
            "triangles": encode_array(np.asarray(case.triangles)),
            "slack": encode_array(slack),
            "rays": {"origins": encode_array(np.asarray(case.origins, np.float32)),
                     "directions": encode_array(np.asarray(case.directions, np.float32)),
                     "tmin": encode_array(np.asarray(case.tmin, np.float32)),
                     "tmax": encode_array(np.asarray(case.tmax, np.float32)),
                     "kinds": [str(x) for x in case.ray_kinds]},
        },
        "cull": culls[-1] if culls else None,
        "error": error,
        "answers": [_result_json(c, r) for c, r in pairs],
    }
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(_dumps(rec))
    tmp.replace(path)  # atomic: concurrent readers never see half a file
    return path


def _dumps(rec) -> str:
    """JSON with the top levels indented and every value (arrays, trees) on one line."""
    def compact(v):
        return json.dumps(v, separators=(",", ":"), allow_nan=False)

    def block(d, indent):
        pad = " " * indent
        items = []
        for key, v in d.items():
            if isinstance(v, dict) and indent < 4 and key not in ("call",) and not {"dtype", "shape"} <= set(v):
                items.append(f"{pad}{json.dumps(key)}: {block(v, indent + 2)}")
            elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v) and key == "answers":
                inner = ",\n".join(f"{pad}  {block(x, indent + 4)}" for x in v)
                items.append(f"{pad}{json.dumps(key)}: [\n{inner}\n{pad}]")
            else:
                items.append(f"{pad}{json.dumps(key)}: {compact(v)}")
        return "{\n" + ",\n".join(items) + "\n" + " " * (indent - 2) + "}"

    return block(rec, 2) + "\n"


def read(path) -> Record:
    """Decode a repro file (any version up to :data:`VERSION`) into a :class:`Record`. A file
    that cannot be read or is not a repro file raises ValueError naming it and the problem."""
    path = pathlib.Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read it ({getattr(e, 'strerror', None) or e})") from e
    try:
        rec = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from e
    if not isinstance(rec, dict):
        raise ValueError(f"{path}: not a repro file (a JSON {type(rec).__name__}, expected an object)")
    try:
        return _record(rec, path)
    except KeyError as e:
        raise ValueError(f"{path}: not a valid repro file: no field {e.args[0]!r}") from e
    except (TypeError, AttributeError, IndexError, ValueError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(msg if msg.startswith(str(path)) else f"{path}: not a valid repro file: {msg}") from e


def _record(rec: dict, path: pathlib.Path) -> Record:
    if rec.get("format") != FORMAT:
        raise ValueError(f"{path}: format={rec.get('format')!r}, expected {FORMAT!r}")
    version = rec.get("version")
    if not isinstance(version, int) or version < 1:
        raise ValueError(f"{path}: version={version!r} is not a positive integer")
    if version > VERSION:
        raise ValueError(f"{path}: version={version} is newer than this reader ({VERSION}); "
                         "update trail")
    c = rec["case"]
    rays = c["rays"]
    slack = decode_array(c["slack"], where="slack")
    tmin = decode_array(rays["tmin"], where="tmin").reshape(-1)
    case = _make_case(
        width=c["width"], k=c["k"], tree=_tree_from_json(c["tree"]),
        triangles=decode_array(c["triangles"], where="triangles"),
        slack=float(slack) if slack.ndim == 0 else slack,
        shape=c.get("shape", "repro"), geometry=c.get("geometry", "repro"),
        origins=decode_array(rays["origins"], where="origins").reshape(-1, 3),
        directions=decode_array(rays["directions"], where="directions").reshape(-1, 3),
        tmin=tmin, tmax=decode_array(rays["tmax"], where="tmax").reshape(-1),
        ray_kinds=tuple(rays.get("kinds") or ["repro"] * len(tmin)))
    answers = [_result_from_json(a) for a in rec.get("answers", [])]
    return Record(case=case, property=rec["property"], answers=answers, cull=rec.get("cull"),
                  error=rec.get("error"), note=rec.get("note", ""), expect=rec.get("expect", "pass"),
                  origin=rec.get("origin") or {}, version=version, path=path, impl=rec.get("impl"))


def _make_case(**fields):
    from properties.strategies import Case
    from trail.topology import from_topology

    bvh = from_topology(fields["tree"], fields["triangles"], width=fields["width"],
                        slack=fields["slack"])
    return Case(**fields, bvh=bvh)


def load(path):
    """The :class:`~properties.strategies.Case` of a repro file, its BVH rebuilt with
    :func:`trail.topology.from_topology` (and validated)."""
    return read(path).case


# --------------------------------------------------------------------------------- replay

def _f(x) -> str:
    x = np.asarray(x)
    if x.dtype.kind != "f":
        return str(x.item())
    v = x.item()
    if np.isnan(v) or np.isinf(v):
        return str(v)
    return f"{x} ({float(v).hex()})"


def _ray_line(case, i) -> str:
    o, d = case.origins[i], case.directions[i]
    return (f"ray {i} ({case.ray_kinds[i]}): origin {[str(x) for x in o]} direction "
            f"{[str(x) for x in d]} interval [{case.tmin[i]}, {case.tmax[i]}]")


def _answer_line(label, a, i) -> str:
    get = (lambda f: a[f]) if isinstance(a, dict) else (lambda f: getattr(a, f))
    leaves = get("leaves")
    seq = leaves[i] if isinstance(leaves, list) else np.asarray(leaves)[i, :int(get("n_leaves")[i])].tolist()
    stats = get("stats")

    def stat(f):
        x = stats.get(f) if isinstance(stats, dict) else getattr(stats, f)
        return "?" if x is None else x[i]

    def at(f, fmt=str):
        x = get(f)
        return "?" if x is None else fmt(x[i])

    return (f"{label:>26}: t={_f(get('t')[i])} prim={get('prim')[i]} u={at('u', _f)} "
            f"v={at('v', _f)} hits={at('n_hits')} steps={stat('steps')} restarts={stat('restarts')} "
            f"leaves={seq}")


def _differs_on(a, b, i) -> bool:
    def g(x, f):
        return x[f] if isinstance(x, dict) else getattr(x, f)
    return not all(_same(np.asarray(g(a, f))[i], np.asarray(g(b, f))[i]) for f in ("t", "prim", "u", "v")
                   if g(a, f) is not None and g(b, f) is not None)


def replay(path, impl=None) -> tuple:
    """Re-run the repro file's property on its case against the current traversal: the
    implementation the file records (trail's own kernels when it records none), or ``impl``
    (an object or MODULE:NAME) when given.

    Returns ``(passed, report)``: ``passed`` is True when the property holds; ``report`` says
    so or gives the failure, then shows, ray by ray, the two stored answers and what the same
    two traversals answer now, marking every ray where they differ. ValueError (naming the
    file) when it cannot be read, is no repro file, or names an implementation that does not
    load."""
    from properties.theorems import REPLAYABLE

    rec = read(path)
    if rec.property not in REPLAYABLE:
        raise ValueError(f"{rec.path}: property={rec.property!r} is not one of {sorted(REPLAYABLE)}")
    case = rec.case
    target = rec.impl if impl is None else impl
    spec = _spec(target)
    obj = _implementation(target) if isinstance(target, str) else target
    cap = capture(case, rec.property, impl=obj if spec is not None else None)
    passed = cap.error is None
    out = [f"repro {rec.path} (format v{rec.version}): property {rec.property}, width {case.width}, "
           f"k {case.k}, {case.bvh.num_nodes} nodes, {len(case.triangles)} triangles, "
           f"{len(case.origins)} rays, implementation {spec or 'trail (properties.harness:TRAIL)'}"]
    if rec.note:
        out.append(f"note: {rec.note}")
    if rec.origin.get("found_with"):
        out.append(f"found with: {rec.origin['found_with']}")
    if passed:
        out.append(f"PASS: {rec.property} holds against the current traversal.")
    else:
        msg = str(cap.error)
        cut = msg.find("\nwidth=")
        out.append(f"FAIL ({cap.signature}): {msg[:cut] if cut > 0 else msg[:2000]}")
    if rec.error:
        first = rec.error.split("\nwidth=")[0]
        out.append(f"at save time: {first}")
    if spec is not None and obj is not None:
        _LOADED.setdefault(spec, obj)  # the object given, not a fresh load, answers "now"
    now = [(c if spec == rec.impl else dataclasses.replace(c, impl=spec if c.algorithm != "brute" else None),
            None) for c, _ in rec.answers]
    now = [(c, c.run(case)) for c, _ in now]
    for i in range(len(case.origins)):
        lines = [_ray_line(case, i)]
        differs = False
        for (c, stored), (_, cur) in zip(rec.answers, now):
            lines.append(_answer_line(f"{c.label} (stored)", stored, i))
            lines.append(_answer_line(f"{c.label} (now)", cur, i))
        if len(now) == 2 and _differs_on(now[0][1], now[1][1], i):
            differs = True
            lines.append(f"{'':>26}  <-- {now[0][0].label} and {now[1][0].label} disagree now")
        if len(rec.answers) == 2 and _differs_on(rec.answers[0][1], rec.answers[1][1], i):
            lines.append(f"{'':>26}  <-- they disagreed at save time")
        if differs or len(case.origins) <= 4:
            out.extend(lines)
    return passed, "\n".join(out)


def corpus_files(folder=None) -> list:
    """Repro files (``*.json``) under ``folder`` (default ``fuzz/corpus``), sorted."""
    folder = pathlib.Path(__file__).resolve().parent / "corpus" if folder is None else pathlib.Path(folder)
    return sorted(folder.glob("*.json"))


def describe(paths: Iterable) -> str:  # pragma: no cover - a convenience for the shell
    lines = []
    for p in paths:
        r = read(p)
        lines.append(f"{p}: {r.property}, width {r.case.width}, k {r.case.k}, "
                     f"{len(r.case.triangles)} triangles, {len(r.case.origins)} rays; {r.note}")
    return "\n".join(lines)


def _main(argv: Optional[Sequence[str]] = None) -> int:  # pragma: no cover
    import argparse

    p = argparse.ArgumentParser(prog="python -m fuzz.repro", description="replay repro files")
    p.add_argument("paths", nargs="*", help="repro files (default: fuzz/corpus/*.json)")
    a = p.parse_args(argv)
    bad = 0
    for path in a.paths or corpus_files():
        ok, report = replay(path)
        print(report, end="\n\n")
        bad += not ok
    return 1 if bad else 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(_main())
