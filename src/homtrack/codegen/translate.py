"""A jaxpr interpreted with CasADi SX scalars: the JAX implementation, as an expression graph.

Each value of the jaxpr is a numpy array: numeric where it does not depend on the inputs (it is
then computed by JAX itself, by binding the primitive, so constant parts follow JAX's semantics
exactly), or of ``dtype=object`` holding one ``casadi.SX`` scalar per entry where it does.
Control flow is resolved at translation time where it can be: a ``while`` loop whose condition
is a constant (``fori_loop`` with fixed bounds) is unrolled, ``scan`` is unrolled, ``cond`` on a
symbolic index becomes selections. Indexing with symbolic indices (a spline's segment, a pivot
row) becomes a selection over the index's possible values.

A primitive with no translation raises :class:`UnsupportedPrimitive` naming it and the user's
source line that produced it.
"""

from __future__ import annotations

import itertools
from typing import Any, Callable, Sequence

import casadi as ca
import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

SX = ca.SX


class UnsupportedPrimitive(ValueError):
    """A primitive (or a use of one) that the translator cannot turn into C."""


_ENCLOSING: list = []  # the call equations (jit, custom_jvp, ...) being interpreted, outermost first


def _source(eqn) -> str:
    """The user's line for ``eqn``: its own, else that of the innermost enclosing call (JAX's
    library functions, ``jnp.sort`` say, are a call whose body has no user frame)."""
    from jax._src import source_info_util

    for e in [eqn, *reversed(_ENCLOSING)]:
        try:
            where = source_info_util.summarize(e.source_info)
        except Exception:  # noqa: BLE001 - the location is a courtesy; the primitive is the message
            where = ""
        if where:
            return where
    return "an unknown source line"


def _refuse(eqn, why: str = "") -> UnsupportedPrimitive:
    extra = f" ({why})" if why else ""
    return UnsupportedPrimitive(
        f"the C translator does not support the JAX primitive '{eqn.primitive.name}'{extra}, produced at "
        f"{_source(eqn)}; write that step with supported operations (elementwise arithmetic, "
        "dot products, indexing, where, fori_loop with fixed bounds)")


def is_symbolic(x) -> bool:
    return isinstance(x, np.ndarray) and x.dtype == object


def _obj(x) -> np.ndarray:
    """An object array of SX scalars for ``x`` (numeric or symbolic)."""
    if is_symbolic(x):
        return x
    a = np.asarray(x)
    out = np.empty(a.shape, dtype=object)
    for i, v in np.ndenumerate(a):
        out[i] = SX(float(v))
    return out


def _map(fn: Callable, *xs) -> np.ndarray:
    arrs = np.broadcast_arrays(*[_obj(x) for x in xs])
    out = np.empty(arrs[0].shape, dtype=object)
    for i in np.ndindex(out.shape):
        out[i] = fn(*(a[i] for a in arrs))
    return out


def symbols(name: str, shape: Sequence[int]) -> tuple[SX, np.ndarray]:
    """A column of fresh SX symbols and the same entries as an object array of ``shape``
    (row-major, as numpy and C lay them out)."""
    size = int(np.prod(shape, dtype=int))
    col = SX.sym(name, size)
    arr = np.empty(size, dtype=object)
    for k in range(size):
        arr[k] = col[k]
    return col, arr.reshape(tuple(shape))


def column(x) -> SX:
    """An array (numeric or symbolic) as one SX column, row-major."""
    flat = _obj(np.asarray(x, dtype=object) if not isinstance(x, np.ndarray) else x).reshape(-1)
    return ca.vertcat(*flat) if flat.size else SX(0, 1)


# --- elementwise --------------------------------------------------------------------------------

def _trunc(x):
    return ca.if_else(x >= 0, ca.floor(x), ca.ceil(x))


def _is_int(aval) -> bool:
    return jnp.issubdtype(aval.dtype, jnp.integer)


def _is_bool(aval) -> bool:
    return aval.dtype == jnp.bool_


def _round_half_even(x):
    r = ca.floor(x + 0.5)
    tie = (r - x) == 0.5
    odd = ca.fmod(r, 2) != 0
    return ca.if_else(ca.logic_and(tie, odd), r - 1, r)


_UNARY: dict[str, Callable] = {
    "neg": lambda x: -x, "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos,
    "atan": ca.atan, "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh, "asinh": ca.asinh, "acosh": ca.acosh,
    "atanh": ca.atanh, "exp": ca.exp, "log": ca.log, "log1p": ca.log1p, "expm1": ca.expm1, "sqrt": ca.sqrt,
    "rsqrt": lambda x: 1.0 / ca.sqrt(x), "abs": ca.fabs, "sign": ca.sign, "floor": ca.floor, "ceil": ca.ceil,
    "erf": ca.erf, "square": lambda x: x * x, "logistic": lambda x: 1.0 / (1.0 + ca.exp(-x)),
    "exp2": lambda x: ca.exp(x * np.log(2.0)), "cbrt": lambda x: ca.sign(x) * ca.fabs(x) ** (1.0 / 3.0),
    "is_finite": lambda x: ca.fabs(x) < ca.inf, "copy": lambda x: x, "copy_p": lambda x: x,
    "real": lambda x: x, "reduce_precision": lambda x: x, "optimization_barrier": lambda x: x,
}

_BINARY: dict[str, Callable] = {
    "add": lambda a, b: a + b, "add_any": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b,
    "pow": lambda a, b: a ** b, "atan2": ca.atan2, "max": ca.fmax, "min": ca.fmin,
    "eq": lambda a, b: a == b, "ne": lambda a, b: a != b, "lt": lambda a, b: a < b, "le": lambda a, b: a <= b,
    "gt": lambda a, b: a > b, "ge": lambda a, b: a >= b,
    # total-order comparisons (searchsorted's): the same as lt/le except on NaN and -0 vs +0
    "lt_to": lambda a, b: a < b, "le_to": lambda a, b: a <= b, "copysign": ca.copysign,
}


def _elementwise(eqn, args):
    name = eqn.primitive.name
    out_aval = eqn.outvars[0].aval
    if name in _UNARY:
        return _map(_UNARY[name], args[0])
    if name == "integer_pow":
        y = int(eqn.params["y"])
        if y == 2:
            return _map(lambda x: x * x, args[0])
        return _map(lambda x: x ** y if y > 0 else 1.0 / (x ** (-y)), args[0])
    if name == "div":
        if _is_int(out_aval):
            return _map(lambda a, b: _trunc(a / b), *args)
        return _map(lambda a, b: a / b, *args)
    if name == "rem":
        return _map(lambda a, b: ca.fmod(a, b), *args)
    if name == "round":
        method = eqn.params.get("rounding_method")
        if int(method) == 0:  # away from zero
            return _map(lambda x: ca.sign(x) * ca.floor(ca.fabs(x) + 0.5), args[0])
        return _map(_round_half_even, args[0])
    if name in ("and", "or", "xor", "not"):
        if not (_is_bool(out_aval)):
            raise _refuse(eqn, "bitwise operations on symbolic integers")
        fn = {"and": ca.logic_and, "or": ca.logic_or, "xor": lambda a, b: a != b, "not": ca.logic_not}[name]
        return _map(fn, *args)
    if name in _BINARY:
        return _map(_BINARY[name], *args)
    if name == "select_n":
        which, *cases = args
        if len(cases) == 1:
            return _obj(cases[0])

        def sel(w, *cs):
            out = cs[-1]
            for k in range(len(cs) - 2, -1, -1):
                out = ca.if_else(w == k if len(cs) > 2 else ca.logic_not(w), cs[k], out)
            return out
        return _map(sel, which, *cases)
    if name == "clamp":
        lo, x, hi = args
        return _map(lambda lo_, x_, hi_: ca.fmin(ca.fmax(x_, lo_), hi_), lo, x, hi)
    if name == "convert_element_type":
        x = args[0]
        if _is_bool(out_aval):
            return _map(lambda v: v != 0, x)
        if _is_int(out_aval) and not _is_int(eqn.invars[0].aval) and not _is_bool(eqn.invars[0].aval):
            return _map(_trunc, x)
        return _obj(x)
    return None


# --- structural (linear, index-free) ------------------------------------------------------------

def _structural(eqn, args):
    """Primitives that move entries without arithmetic: applied to an array of entry ids with JAX
    itself, then the ids mapped back to the symbolic entries. ``None`` if not one of them."""
    name = eqn.primitive.name
    # Each of these takes the symbolic operand(s) first and numeric parameters (or none) after.
    movers = {"broadcast_in_dim": 1, "reshape": 1, "squeeze": 1, "expand_dims": 1, "transpose": 1,
              "slice": 1, "rev": 1, "concatenate": None, "stack": None, "pad": 2, "dynamic_slice": 1,
              "dynamic_update_slice": 2, "gather": 1, "scatter": None}
    if name not in movers:
        return None
    if name in ("concatenate", "stack"):
        data = list(args)
        params_args: list = []
    elif name == "scatter":
        data = [args[0], args[2]]
        params_args = [args[1]]
    elif name == "pad":
        data = [args[0], args[1]]
        params_args = []
    elif name == "dynamic_update_slice":
        data = [args[0], args[1]]
        params_args = list(args[2:])
    elif movers[name] == 1:
        data = [args[0]]
        params_args = list(args[1:])
    else:
        return None
    if any(is_symbolic(p) for p in params_args):
        return None  # symbolic indices: see _dynamic_index
    objs = [_obj(d) for d in data]
    pool = np.concatenate([o.reshape(-1) for o in objs]) if objs else np.empty(0, dtype=object)
    offset = 0
    ids = []
    for o in objs:
        ids.append(np.arange(offset, offset + o.size, dtype=np.int64).reshape(o.shape))
        offset += o.size
    if name == "scatter":
        call = [ids[0], params_args[0], ids[1]]
    elif name == "pad":
        call = [ids[0], ids[1]]
    elif name == "dynamic_update_slice":
        call = [ids[0], ids[1], *params_args]
    else:
        call = [*ids, *params_args]
    out_ids = np.asarray(eqn.primitive.bind(*[jnp.asarray(c) for c in call], **_int_params(eqn)))
    return _take_filled(pool, out_ids, None)


def _int_params(eqn) -> dict:
    """The equation's parameters with any dtype-bearing ones adjusted for int64 id arrays."""
    params = dict(eqn.params)
    if eqn.primitive.name == "gather" and params.get("fill_value") is not None:
        params["fill_value"] = -1
    return params


# --- reductions, contractions ------------------------------------------------------------------

def _reduce(eqn, x):
    name = eqn.primitive.name
    axes = tuple(eqn.params["axes"])
    x = _obj(x)
    keep = [d for d in range(x.ndim) if d not in axes]
    moved = np.transpose(x, keep + list(axes)).reshape(tuple(x.shape[d] for d in keep) + (-1,))
    out = np.empty(moved.shape[:-1], dtype=object)
    for i in np.ndindex(out.shape):
        vals = list(moved[i])
        if name == "reduce_sum":
            acc = vals[0] if vals else SX(0.0)
            for v in vals[1:]:
                acc = acc + v
        elif name == "reduce_prod":
            acc = vals[0] if vals else SX(1.0)
            for v in vals[1:]:
                acc = acc * v
        elif name == "reduce_max":
            acc = vals[0] if vals else SX(-np.inf)
            for v in vals[1:]:
                acc = ca.fmax(acc, v)
        elif name == "reduce_min":
            acc = vals[0] if vals else SX(np.inf)
            for v in vals[1:]:
                acc = ca.fmin(acc, v)
        elif name == "reduce_and":
            acc = vals[0] if vals else SX(1.0)
            for v in vals[1:]:
                acc = ca.logic_and(acc, v)
        elif name == "reduce_or":
            acc = vals[0] if vals else SX(0.0)
            for v in vals[1:]:
                acc = ca.logic_or(acc, v)
        else:
            raise _refuse(eqn)
        out[i] = acc
    return out


def _argreduce(eqn, x):
    axis = int(eqn.params["axes"][0])
    better = (lambda a, b: a > b) if eqn.primitive.name == "argmax" else (lambda a, b: a < b)
    x = np.moveaxis(_obj(x), axis, -1)
    out = np.empty(x.shape[:-1], dtype=object)
    for i in np.ndindex(out.shape):
        best, idx = x[i][0], SX(0.0)
        for k in range(1, x.shape[-1]):
            c = better(x[i][k], best)
            best = ca.if_else(c, x[i][k], best)
            idx = ca.if_else(c, k, idx)
        out[i] = idx
    return out


def _dot_general(eqn, a, b):
    (ca_, cb), (ba, bb) = eqn.params["dimension_numbers"]
    a, b = _obj(a), _obj(b)
    fa = [d for d in range(a.ndim) if d not in ca_ and d not in ba]
    fb = [d for d in range(b.ndim) if d not in cb and d not in bb]
    A = np.transpose(a, list(ba) + fa + list(ca_))
    B = np.transpose(b, list(bb) + list(cb) + fb)
    nb = int(np.prod([a.shape[d] for d in ba], dtype=int))
    m = int(np.prod([a.shape[d] for d in fa], dtype=int))
    k = int(np.prod([a.shape[d] for d in ca_], dtype=int))
    n = int(np.prod([b.shape[d] for d in fb], dtype=int))
    A = A.reshape(nb, m, k)
    B = B.reshape(nb, k, n)
    out = np.empty((nb, m, n), dtype=object)
    for bi, i, j in itertools.product(range(nb), range(m), range(n)):
        acc = None
        for kk in range(k):
            term = A[bi, i, kk] * B[bi, kk, j]
            acc = term if acc is None else acc + term
        out[bi, i, j] = SX(0.0) if acc is None else acc
    shape = [a.shape[d] for d in ba] + [a.shape[d] for d in fa] + [b.shape[d] for d in fb]
    return out.reshape(shape)


def _cumulative(eqn, x):
    name = eqn.primitive.name
    axis = int(eqn.params["axis"])
    reverse = bool(eqn.params.get("reverse", False))
    op = {"cumsum": lambda a, b: a + b, "cumprod": lambda a, b: a * b, "cummax": ca.fmax,
          "cummin": ca.fmin}[name]
    x = np.moveaxis(_obj(x), axis, -1).copy()
    order = range(x.shape[-1] - 1, -1, -1) if reverse else range(x.shape[-1])
    for i in np.ndindex(x.shape[:-1]):
        acc = None
        for k in order:
            acc = x[i][k] if acc is None else op(acc, x[i][k])
            x[i + (k,)] = acc
    return np.moveaxis(x, -1, axis)


def _triangular_solve(eqn, a, b):
    p = eqn.params
    a, b = _obj(a), _obj(b)
    if a.ndim != 2:
        raise _refuse(eqn, "batched triangular solves")
    A = a.T if p["transpose_a"] else a
    lower = bool(p["lower"]) != bool(p["transpose_a"])
    unit = bool(p["unit_diagonal"])
    left = bool(p["left_side"])
    B = b if left else b.T
    At = A if left else A.T
    low = lower if left else not lower
    n = A.shape[0]
    X = np.empty(B.shape, dtype=object)
    rows = range(n) if low else range(n - 1, -1, -1)
    for j in range(B.shape[1]):
        for i in rows:
            acc = B[i, j]
            others = range(i) if low else range(i + 1, n)
            for k in others:
                acc = acc - At[i, k] * X[k, j]
            X[i, j] = acc if unit else acc / At[i, i]
    return X if left else X.T


# --- symbolic indices -------------------------------------------------------------------------

_MAX_CASES = 4096


def _dynamic_index(eqn, args):
    """Gather or dynamic_slice with symbolic indices: every entry of the result is a selection,
    over the values its index can take, of what the numeric operation gives for each value.

    A gather's result entries each depend on one index vector (their batch position), so each
    position is enumerated on its own, with the others held: the cases grow with the positions,
    not as their product. Values below 0 and at or past the axis's length stand for the ranges
    the primitive clamps or fills."""
    name = eqn.primitive.name
    if name not in ("gather", "dynamic_slice"):
        raise _refuse(eqn, "symbolic indices")
    operand_obj = _obj(args[0])
    ids = jnp.asarray(np.arange(operand_obj.size, dtype=np.int64).reshape(operand_obj.shape))
    pool = operand_obj.reshape(-1)
    fill = SX(np.nan) if jnp.issubdtype(eqn.outvars[0].aval.dtype, jnp.inexact) else SX(0.0)
    bound = max(operand_obj.shape) if operand_obj.ndim else 1
    values = list(range(-1, bound + 1))
    dtype = eqn.invars[1].aval.dtype

    def cond_for(sym, case):
        cond = None
        for sv, v in zip(sym, case):
            c = sv <= -1 if v == -1 else (sv >= bound if v == bound else sv == v)
            cond = c if cond is None else ca.logic_and(cond, c)
        return cond

    def entry(i):
        return pool[i] if i >= 0 else fill

    if name == "gather":
        idx = _obj(args[1]) if is_symbolic(args[1]) else np.asarray(args[1])
        K = idx.shape[-1] if idx.ndim else 1
        batch = idx.reshape(-1, K)
        base = np.zeros(batch.shape, dtype=np.int64)
        symbolic_pos = []
        for b in range(batch.shape[0]):
            for k in range(K):
                e = batch[b, k]
                if isinstance(e, SX) and not e.is_constant():
                    symbolic_pos.append(b)
                    break
        for b in range(batch.shape[0]):
            for k in range(K):
                e = batch[b, k]
                if b not in symbolic_pos:
                    base[b, k] = int(float(e)) if isinstance(e, SX) else int(e)

        def apply(arr):
            return np.asarray(eqn.primitive.bind(ids, jnp.asarray(arr.reshape(idx.shape).astype(dtype)),
                                                 **_int_params(eqn)))

        first = apply(base)
        result = _take_filled(pool, first, fill)
        if len(values) ** K > _MAX_CASES:
            raise _refuse(eqn, f"indexing with {K} symbolic indices per entry into an array of shape "
                               f"{operand_obj.shape}: too many cases to select among")
        for b in sorted(set(symbolic_pos)):
            sym = [batch[b, k] for k in range(K)]
            cases = list(itertools.product(values, repeat=K))
            outs = []
            for case in cases:
                arr = base.copy()
                arr[b] = case
                outs.append(apply(arr))
            stacked = np.stack(outs)
            moved = np.any(stacked != stacked[:1], axis=0)
            for o in zip(*np.nonzero(moved)):
                acc = entry(int(stacked[0][o]))
                for case, out in zip(cases[1:], outs[1:]):
                    acc = ca.if_else(cond_for(sym, case), entry(int(out[o])), acc)
                result[o] = acc
        return result
    starts = list(args[1:])
    positions = [k for k, st in enumerate(starts) if is_symbolic(st)]
    if len(values) ** len(positions) > _MAX_CASES:
        raise _refuse(eqn, f"slicing at {len(positions)} symbolic offsets into an array of shape "
                           f"{operand_obj.shape}: too many cases to select among")
    sym = [np.asarray(starts[k]).reshape(()).item() for k in positions]

    def apply_slice(case):
        vals = [jnp.asarray(np.asarray(st, dtype=dtype)) if not is_symbolic(st) else None for st in starts]
        for p_, v in zip(positions, case):
            vals[p_] = jnp.asarray(np.asarray(v, dtype=dtype))
        return np.asarray(eqn.primitive.bind(ids, *vals, **eqn.params))

    cases = list(itertools.product(values, repeat=len(positions)))
    outs = [apply_slice(c) for c in cases]
    result = _take_filled(pool, outs[0], fill)
    for o in np.ndindex(result.shape):
        acc = entry(int(outs[0][o]))
        for case, out in zip(cases[1:], outs[1:]):
            if out[o] != outs[0][o]:
                acc = ca.if_else(cond_for(sym, case), entry(int(out[o])), acc)
        result[o] = acc
    return result


def _take_filled(pool: np.ndarray, ids: np.ndarray, fill) -> np.ndarray:
    """``pool[ids]`` as an object array of ``ids``'s shape (numpy returns a bare element for 0-d
    ``ids``), ``fill`` where an id is negative (a gather's out-of-bounds fill)."""
    out = np.empty(ids.shape, dtype=object)
    for i in np.ndindex(ids.shape):
        out[i] = pool[int(ids[i])] if ids[i] >= 0 else fill
    return out


# --- the interpreter --------------------------------------------------------------------------

def _sub_jaxpr(eqn):
    for key in ("jaxpr", "call_jaxpr", "fun_jaxpr"):
        if key in eqn.params:
            j = eqn.params[key]
            return j if isinstance(j, jcore.ClosedJaxpr) else jcore.ClosedJaxpr(j, ())
    return None


def _bind_numeric(eqn, args):
    out = eqn.primitive.bind(*[jnp.asarray(a) for a in args], **eqn.params)
    outs = out if eqn.primitive.multiple_results else [out]
    return [np.asarray(o) for o in outs]


def eval_jaxpr(closed: jcore.ClosedJaxpr, args: Sequence[Any]) -> list:
    """The outputs of ``closed`` for ``args`` (numeric or symbolic arrays)."""
    return _eval(closed.jaxpr, [np.asarray(c) for c in closed.consts], list(args))


def _eval(jaxpr, consts, args):
    env: dict = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return np.asarray(v.val)
        return env[v]

    for v, c in zip(jaxpr.constvars, consts):
        env[v] = c
    for v, a in zip(jaxpr.invars, args):
        env[v] = a
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        outs = _eqn(eqn, ins)
        for v, o in zip(eqn.outvars, outs):
            if not isinstance(v, jcore.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _eqn(eqn, ins):
    return [o if isinstance(o, np.ndarray) else _scalar(o) for o in _eqn_rule(eqn, ins)]


def _scalar(x) -> np.ndarray:
    out = np.empty((), dtype=object)
    out[()] = x
    return out


def _eqn_rule(eqn, ins):
    name = eqn.primitive.name
    if not any(is_symbolic(a) for a in ins) and name not in ("while", "scan", "cond"):
        try:
            return _bind_numeric(eqn, ins)
        except Exception:  # noqa: BLE001 - fall through to the symbolic rules
            pass
    if name in ("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint", "custom_jvp_call",
                "custom_vjp_call", "custom_vjp_call_jaxpr", "custom_lin"):
        sub = _sub_jaxpr(eqn)
        if sub is None:
            raise _refuse(eqn)
        n = len(sub.jaxpr.invars)
        _ENCLOSING.append(eqn)
        try:
            return _eval(sub.jaxpr, [np.asarray(c) for c in sub.consts], ins[:n])
        finally:
            _ENCLOSING.pop()
    if name == "call_hi_primitive":
        # A high-level primitive (jnp.searchsorted's in recent JAX) is its expansion into ordinary
        # primitives, traced at its operands' shapes and interpreted like any other jaxpr.
        prim = eqn.params["_prim"]
        avals = [jax.ShapeDtypeStruct(v.aval.shape, v.aval.dtype) for v in eqn.invars]
        sub = jax.make_jaxpr(prim.expand)(*avals)
        return _eval(sub.jaxpr, [np.asarray(c) for c in sub.consts], ins)
    if name == "while":
        return _while(eqn, ins)
    if name == "scan":
        return _scan(eqn, ins)
    if name == "cond":
        return _cond(eqn, ins)
    out = _elementwise(eqn, ins)
    if out is not None:
        return [out]
    if name in ("reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "reduce_and", "reduce_or"):
        return [_reduce(eqn, ins[0])]
    if name in ("argmax", "argmin"):
        return [_argreduce(eqn, ins[0])]
    if name == "dot_general":
        return [_dot_general(eqn, *ins)]
    if name in ("cumsum", "cumprod", "cummax", "cummin"):
        return [_cumulative(eqn, ins[0])]
    if name == "triangular_solve":
        return [_triangular_solve(eqn, *ins)]
    if name == "scatter-add" or name == "scatter_add":
        return [_scatter_add(eqn, ins)]
    if name == "scatter-mul" or name == "scatter_mul":
        return [_scatter_mul(eqn, ins)]
    if name == "split":
        return _split(eqn, ins[0])
    if name == "unstack":  # x -> the slices along an axis (the transpose of a stack)
        x = np.moveaxis(_obj(ins[0]), int(eqn.params["axis"]), 0)
        return [x[k] for k in range(x.shape[0])]
    out = _structural(eqn, ins)
    if out is not None:
        return [out]
    if name in ("gather", "dynamic_slice"):
        return [_dynamic_index(eqn, ins)]
    raise _refuse(eqn)


def _split(eqn, x):
    axis = int(eqn.params["axis"])
    sizes = eqn.params["sizes"]
    cuts = np.cumsum(sizes)[:-1]
    return list(np.split(_obj(x), cuts, axis=axis))


def _scatter_add(eqn, ins):
    operand, indices, updates = ins
    if is_symbolic(indices):
        raise _refuse(eqn, "scatter-add at symbolic indices")
    op, up = _obj(operand), _obj(updates)
    # Linear in (operand, updates) for fixed indices: the 0/1 coefficients come from JAX.
    coeff = jax.jacfwd(lambda a, u: eqn.primitive.bind(a, jnp.asarray(indices), u, **eqn.params),
                           argnums=(0, 1))(jnp.zeros(op.shape), jnp.zeros(up.shape))
    Ca = np.asarray(coeff[0]).reshape(op.size, op.size)
    Cu = np.asarray(coeff[1]).reshape(op.size, up.size)
    pool_a, pool_u = op.reshape(-1), up.reshape(-1)
    out = np.empty(op.size, dtype=object)
    for i in range(op.size):
        acc = None
        for j in np.flatnonzero(Ca[i]):
            term = pool_a[j] if Ca[i, j] == 1 else Ca[i, j] * pool_a[j]
            acc = term if acc is None else acc + term
        for j in np.flatnonzero(Cu[i]):
            term = pool_u[j] if Cu[i, j] == 1 else Cu[i, j] * pool_u[j]
            acc = term if acc is None else acc + term
        out[i] = SX(0.0) if acc is None else acc
    return out.reshape(op.shape)


def _scatter_mul(eqn, ins):
    """``operand.at[idx].multiply(updates)`` at fixed indices (a spline's ``lam.at[1:]``):
    each entry is its operand entry times the updates that land on it, found by JAX itself
    (one numeric scatter per update: on ones, only that update set to 2)."""
    operand, indices, updates = ins
    if is_symbolic(indices):
        raise _refuse(eqn, "scatter-mul at symbolic indices")
    op, up = _obj(operand), _obj(updates)
    ones_op, idx = jnp.ones(op.shape), jnp.asarray(indices)
    out = op.reshape(-1).copy()
    pool_u = up.reshape(-1)
    for j in range(up.size):
        probe = np.ones(up.size)
        probe[j] = 2.0
        hit = np.asarray(eqn.primitive.bind(ones_op, idx, jnp.asarray(probe.reshape(up.shape)), **eqn.params))
        for i in np.flatnonzero(hit.reshape(-1) != 1.0):
            out[i] = out[i] * pool_u[j]
    return out.reshape(op.shape)


def _concrete(x) -> bool:
    if not is_symbolic(x):
        return True
    return all(e.is_constant() for e in x.reshape(-1))


def _numeric(x) -> np.ndarray:
    if not is_symbolic(x):
        return np.asarray(x)
    return np.array([float(e) for e in x.reshape(-1)]).reshape(x.shape)


def _while(eqn, ins):
    p = eqn.params
    cj, bj = p["cond_jaxpr"], p["body_jaxpr"]
    nc, nb = p["cond_nconsts"], p["body_nconsts"]
    cconsts, bconsts, carry = ins[:nc], ins[nc : nc + nb], list(ins[nc + nb :])
    for _ in range(100000):
        c = _eval(cj.jaxpr, [np.asarray(x) for x in cj.consts], [*cconsts, *carry])[0]
        if not _concrete(c):
            raise _refuse(eqn, "a while_loop whose trip count depends on the inputs; use fori_loop with fixed bounds")
        if not bool(_numeric(c)):
            return carry
        carry = _eval(bj.jaxpr, [np.asarray(x) for x in bj.consts], [*bconsts, *carry])
    raise _refuse(eqn, "a loop of more than 100000 iterations")


def _scan(eqn, ins):
    p = eqn.params
    j = p["jaxpr"]
    length, reverse = int(p["length"]), bool(p["reverse"])
    if "ft_in" in p:  # the argument groups as a flat tree (JAX 0.12)
        consts, carry, xs = (list(g) for g in p["ft_in"].update(list(ins)).unpack())

        def split(out):
            c, y = p["ft_out"].update(list(out)).unpack()
            return list(c), list(y)
    else:
        nconsts, ncarry = p["num_consts"], p["num_carry"]
        consts, carry, xs = ins[:nconsts], list(ins[nconsts : nconsts + ncarry]), ins[nconsts + ncarry :]

        def split(out):
            return list(out[:ncarry]), list(out[ncarry:])
    ys_acc: list[list] = []
    order = range(length - 1, -1, -1) if reverse else range(length)
    for i in order:
        x_i = [np.asarray(x)[i] if not is_symbolic(x) else x[i] for x in xs]
        x_i = [v if isinstance(v, np.ndarray) else _scalar(v) for v in x_i]
        carry, ys = split(_eval(j.jaxpr, [np.asarray(c) for c in j.consts], [*consts, *carry, *x_i]))
        ys_acc.append(ys)
    if reverse:
        ys_acc.reverse()
    n_ys = len(eqn.outvars) - len(carry)
    stacked = []
    for k in range(n_ys):
        items = [y[k] for y in ys_acc]
        if not items:
            stacked.append(np.zeros(tuple(eqn.outvars[len(carry) + k].aval.shape)))
        elif all(not is_symbolic(it) for it in items):
            stacked.append(np.stack([np.asarray(it) for it in items]))
        else:
            stacked.append(np.stack([_obj(it) for it in items]))
    return [*carry, *stacked]


def _cond(eqn, ins):
    branches = eqn.params["branches"]
    index, *ops = ins
    if _concrete(index):
        k = int(np.clip(int(_numeric(index)), 0, len(branches) - 1))
        b = branches[k]
        return _eval(b.jaxpr, [np.asarray(c) for c in b.consts], ops)
    outs = [_eval(b.jaxpr, [np.asarray(c) for c in b.consts], ops) for b in branches]
    idx = np.asarray(index).reshape(()).item()
    result = []
    for k_out in range(len(outs[0])):
        acc = _obj(outs[-1][k_out])
        for k in range(len(branches) - 2, -1, -1):
            acc = _map(lambda a, b, c=(idx <= k) if k == 0 else (idx == k): ca.if_else(c, a, b),
                       outs[k][k_out], acc)
        result.append(acc)
    return result


def translate(fn: Callable, example_args: Sequence[Any], names: Sequence[str]) -> tuple[list[SX], list]:
    """``fn`` traced at the shapes of ``example_args`` (a flat list of arrays) and interpreted with
    fresh symbols named ``names``: the input columns and the outputs (arrays, numeric or
    symbolic, in ``fn``'s output order)."""
    closed = jax.make_jaxpr(fn)(*example_args)
    cols, syms = [], []
    for name, ex in zip(names, example_args):
        col, arr = symbols(name, np.shape(ex))
        cols.append(col)
        syms.append(arr)
    return cols, eval_jaxpr(closed, syms)
