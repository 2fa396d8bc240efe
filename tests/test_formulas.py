"""shading.formulas: each per-pixel formula, compiled with ``njit(formula)`` for float32 scalars
as a kernel compiles it, gives the bits of the NumPy path on rows, value by value, including
NaN, infinities and signed zeros; a formula added is a case here by its signature (its float
arguments rows, ``BOOLEAN_ARGS`` its boolean ones)."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from numba import njit

from softpond.shading import formulas

F32 = np.float32
HELPERS = {"maximum", "minimum", "clip", "select"}  # the elementwise helpers, tested on their own below

# Every argument of a formula is a float32 row, but these, boolean uniforms (both values are
# tried): a new formula of float arguments is a case here with no edit (docs/extending.md).
BOOLEAN_ARGS = {"smoothstep": {"step"}, "final_mix": {"luna_demo"}}
SPECIAL = np.array([0.0, -0.0, 1.0, -1.0, 0.5, 2.0, 1e-30, -1e-30, 3e38, np.inf, -np.inf, np.nan], F32)


def _formulas() -> list[str]:
    return sorted(name for name, fn in vars(formulas).items()
                  if inspect.isfunction(fn) and fn.__module__ == formulas.__name__ and not name.startswith("_")
                  and name not in HELPERS)


def _rows(kinds: str, n: int, seed: int) -> list[np.ndarray]:
    """One float32 row per "f" argument: random values of mixed scales, then specials."""
    rng = np.random.default_rng(seed)
    out = []
    for k, kind in enumerate(kinds):
        if kind != "f":
            continue
        r = (rng.standard_normal(n) * 10.0 ** rng.integers(-3, 3, n)).astype(F32)
        r[k % 5::7] = rng.random(len(r[k % 5::7])).astype(F32)  # values in [0, 1], as weights are
        r[:len(SPECIAL)] = np.roll(SPECIAL, k)  # each special against every other across the arguments
        out.append(r)
    return out


def _same_bits(a, b) -> np.ndarray:
    a, b = np.asarray(a, F32), np.asarray(b, F32)
    return (a.view(np.uint32) == b.view(np.uint32)) | (np.isnan(a) & np.isnan(b))


def _kinds(name: str) -> str:
    """The formula's arguments: "f" a float32 row, "b" a boolean uniform (``BOOLEAN_ARGS``)."""
    return "".join("b" if p in BOOLEAN_ARGS.get(name, ()) else "f"
                   for p in inspect.signature(getattr(formulas, name)).parameters)


def test_every_boolean_argument_is_a_formulas_parameter():
    for name, params in BOOLEAN_ARGS.items():
        assert name in _formulas(), f"BOOLEAN_ARGS names {name}, which shading/formulas.py does not define"
        missing = params - set(inspect.signature(getattr(formulas, name)).parameters)
        assert not missing, f"BOOLEAN_ARGS: {name} has no parameter {sorted(missing)}"
    assert all("f" in _kinds(n) for n in _formulas()), "a formula without a float row has no case"


@pytest.mark.parametrize("name", _formulas())
def test_the_compiled_formula_gives_the_rows_bits(name):
    fn = getattr(formulas, name)
    compiled = njit(fn, error_model="numpy")  # as softpond.jit compiles the kernels
    kinds = _kinds(name)
    for flag in (False, True):
        rows = iter(_rows(kinds, 160, seed=len(name)))
        args = [next(rows) if k == "f" else flag for k in kinds]
        with np.errstate(all="ignore"):  # the specials overflow and divide by zero, as pixels may
            want = fn(*[a.copy() if isinstance(a, np.ndarray) else a for a in args])
        assert np.asarray(want).dtype == F32, f"{name}: the row path is not float32"
        n = len(args[kinds.index("f")])
        got = np.empty(n, F32)
        for i in range(n):
            got[i] = compiled(*[a[i] if isinstance(a, np.ndarray) else a for a in args])
        (sig,) = [s for s in compiled.nopython_signatures if s.args[0] == compiled.nopython_signatures[-1].args[0]][-1:]
        assert str(sig.return_type) == "float32", f"{name}: compiled for float32 scalars it returns {sig.return_type}"
        bad = np.flatnonzero(~_same_bits(want, got))
        assert bad.size == 0, (name, flag, [(tuple(a[i] for a in args if isinstance(a, np.ndarray)), want[i], got[i])
                                            for i in bad[:3]])
        if "b" not in kinds:
            break


def test_the_formulas_keep_numpys_rules_on_scalars():
    """The helpers' scalar twins: a tie of signed zeros gives the second operand, NaN
    propagates, clip keeps -0 and NaN (numba's own np.maximum on scalars takes the first
    operand on a tie, which this would catch)."""
    mx = njit(lambda a, b: formulas.maximum(a, b))  # called from compiled code, as the formulas call them
    mn = njit(lambda a, b: formulas.minimum(a, b))
    ck = njit(lambda x, lo, hi: formulas.clip(x, lo, hi))
    sel = njit(lambda c, a, b: formulas.select(c, a, b))
    z, nz, nan = F32(0.0), F32(-0.0), F32(np.nan)
    for a, b in [(nz, z), (z, nz), (nan, z), (z, nan), (F32(1), F32(2))]:
        assert _same_bits(mx(a, b), np.maximum(a, b)) and _same_bits(mn(a, b), np.minimum(a, b)), (a, b)
    for x in (nz, nan, F32(-2), F32(2), F32(0.25)):
        assert _same_bits(ck(x, z, F32(1)), np.clip(x, z, F32(1))), x
    assert sel(True, F32(1), F32(2)) == 1 and sel(False, F32(1), F32(2)) == 2


def test_the_table_check_is_not_vacuous():
    """A restated formula that rounds once more differs from the rows' bits at some value."""
    def restated(c, murk, murk_color):
        return c - murk * c + murk_color  # (1 - murk) c + murk_color, expanded

    rows = _rows("fff", 160, seed=1)
    restated = njit(restated, error_model="numpy")  # once: a new dispatcher per row compiled it 160 times
    got = np.array([restated(*[r[i] for r in rows]) for i in range(160)], F32)
    with np.errstate(all="ignore"):
        assert not _same_bits(formulas.murk_mix(*rows), got).all()


def test_the_v_edge_modulation_is_ipows_power():
    """``v_perturb_mod`` writes |v|^10 out (numba compiles no ``detmath.ipow``); it is
    ``1 - ipow(|v|, V_EDGE_EXPONENT)`` bit for bit, so the spec's exponent is the one computed."""
    from softpond import detmath

    v = np.concatenate([np.linspace(-1.5, 1.5, 4001, dtype=F32), SPECIAL])
    with np.errstate(all="ignore"):
        want = F32(1.0) - detmath.ipow(np.abs(v), formulas.V_EDGE_EXPONENT)
        assert _same_bits(formulas.v_perturb_mod(v), want).all()
