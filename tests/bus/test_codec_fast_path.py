"""The codec's fast path (`messages._validate_fast`) agrees with the full validators.

The fast path only ever accepts; whatever it doubts goes through the full validators,
which alone produce errors. So for any object, `_validate` must give exactly what
`_validate_full` gives: the same typed fields, or the same reason and text.
"""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.bus import encode
from companion.bus import messages as M

from .test_messages import ALL

# JSON-ish values a sender might put in any field, good or bad.
_ATOMS = st.one_of(
    st.none(), st.booleans(), st.integers(-3, 3), st.integers(-2**70, 2**70),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from(
        ["", "uav1", "hold", "online", "estimate", "observation", "uav/1", "x" * 65]))
_VALUES = st.recursive(_ATOMS, lambda inner: st.lists(inner, max_size=7), max_leaves=40)


def _outcome(fn, kind, obj):
    try:
        return ("ok", fn(kind, dict(obj)))
    except M._Invalid as err:  # noqa: SLF001 - the module's own error type
        return ("invalid", err.reason, err.detail)


def _objects():
    """(kind, wire object without "v") of each example message."""
    out = []
    for msg in ALL:
        obj = json.loads(encode(msg))
        del obj["v"]
        out.append((msg.kind, obj))
    return out


@pytest.mark.parametrize(("kind", "obj"), _objects(), ids=lambda x: str(x)[:20])
def test_well_formed_messages_take_the_fast_path(kind, obj):
    fast = M._validate_fast(kind, dict(obj))  # noqa: SLF001
    assert fast is not None
    assert fast == M._validate_full(kind, dict(obj))  # noqa: SLF001


_PROBES = [None, True, False, 0, 1, -1, 3, -(2**70), 2**70, 0.0, -0.0, 2.5, -2.5, 1e308,
           float("nan"), float("inf"), -float("inf"), "", "uav1", "hold", "online",
           "estimate", "observation", "uav/1", "x" * 65, [], [1.0, 2.0], [1.0, 2.0, 3.0],
           [1.0, "a", 3.0], [1.0, float("nan"), 3.0], [1, 2, 3], [True, 2.0, 3.0],
           (1.0, 2.0, 3.0), [[1.0]], {"a": 1}]


def _mutations():
    """Every field of every example set to every probe, dropped, or joined by a surplus
    field; and every vector element set to every scalar probe."""
    for which, (_, obj) in enumerate(_objects()):
        for name in sorted(obj):
            yield which, name, None, "drop"
            for j in range(len(_PROBES)):
                yield which, name, None, j
            value = obj[name]
            if isinstance(value, list):
                for i, elem in enumerate(value):
                    for j in range(24):  # the scalar probes
                        yield which, name, (i, 0) if isinstance(elem, list) else (i,), j
        yield which, "surplus", None, 3


def _apply(which, name, where, probe):
    kind, obj = _objects()[which]
    if probe == "drop":
        del obj[name]
    elif where is None:
        obj[name] = _PROBES[probe]
    elif len(where) == 1:
        obj[name][where[0]] = _PROBES[probe]
    else:
        obj[name][where[0]][where[1]] = _PROBES[probe]
    return kind, obj


def test_every_single_mutation_gives_the_full_paths_answer():
    """Exhaustive over one-field mutations (≈ 2300): the fast path never accepts what
    the full validators refuse, nor changes a value or an error."""
    n_fast = n = 0
    for case in _mutations():
        kind, obj = _apply(*case)
        full = _outcome(M._validate_full, kind, obj)  # noqa: SLF001
        assert _outcome(M._validate, kind, obj) == full, case  # noqa: SLF001
        n += 1
        n_fast += M._validate_fast(kind, dict(obj)) is not None  # noqa: SLF001
    assert n > 2000 and n_fast > 100  # both paths were exercised


@settings(max_examples=300, deadline=None)
@given(which=st.integers(0, len(ALL) - 1), values=st.dictionaries(
    st.sampled_from(sorted({k for _, o in _objects() for k in o} | {"surplus"})), _VALUES,
    max_size=4), drops=st.sets(st.integers(0, 20), max_size=2))
def test_random_multi_field_mutations_give_the_full_paths_answer(which, values, drops):
    kind, obj = _objects()[which]
    names = sorted(obj)
    for d in drops:
        obj.pop(names[d % len(names)], None)
    obj.update(values)
    assert _outcome(M._validate, kind, obj) == _outcome(M._validate_full, kind, obj)  # noqa: SLF001
