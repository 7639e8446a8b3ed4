"""C99 from a CasADi SX function: one routine per export, a header that documents it.

CasADi's own ``CodeGenerator`` writes a general calling convention (argument and result pointer
tables, integer work, memory handles) whose unused parameters fail ``-Wextra -Werror``. The SX
function is already a flat list of scalar instructions (``Function.instruction_*``), so it is
emitted here directly: a single function with the export's named arrays as arguments, the
caller's work array for the intermediate values, no globals, no allocation, no recursion, and
only ``<math.h>``. One source builds in ``double`` (default) or ``float``
(``-D<PREFIX>_FLOAT``); in ``float`` every literal and math function is the ``float`` one.
"""

from __future__ import annotations

import dataclasses
import math
import re

import casadi as ca

_C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclasses.dataclass(frozen=True)
class Port:
    """One array argument of the generated function: ``name``, ``shape`` (row-major in memory)
    and ``doc`` (layout, units, frame) for the header."""

    name: str
    shape: tuple[int, ...]
    doc: str

    @property
    def size(self) -> int:
        return int(math.prod(self.shape)) if self.shape else 1


_MATH = ["sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh", "acosh",
         "atanh", "exp", "log", "log1p", "expm1", "sqrt", "pow", "floor", "ceil", "fmod", "fabs", "fmin",
         "fmax", "copysign", "erf", "hypot"]

_UNARY = {ca.OP_NEG: "(-{0})", ca.OP_SQ: "({0}*{0})", ca.OP_TWICE: "({0}+{0})", ca.OP_NOT: "(!{0})",
          ca.OP_INV: "(R(1.0)/{0})", ca.OP_ASSIGN: "{0}",
          ca.OP_SIGN: "(({0})<R(0.0) ? R(-1.0) : (({0})>R(0.0) ? R(1.0) : ({0})))"}
_BINARY = {ca.OP_ADD: "({0}+{1})", ca.OP_SUB: "({0}-{1})", ca.OP_MUL: "({0}*{1})", ca.OP_DIV: "({0}/{1})",
           ca.OP_LT: "(homtrack_real)({0}<{1})", ca.OP_LE: "(homtrack_real)({0}<={1})",
           ca.OP_EQ: "(homtrack_real)({0}=={1})", ca.OP_NE: "(homtrack_real)({0}!={1})",
           ca.OP_AND: "(homtrack_real)({0}&&{1})", ca.OP_OR: "(homtrack_real)({0}||{1})",
           ca.OP_IF_ELSE_ZERO: "({0} ? {1} : R(0.0))"}
_FUNCS = {ca.OP_EXP: "exp", ca.OP_LOG: "log", ca.OP_SQRT: "sqrt", ca.OP_SIN: "sin", ca.OP_COS: "cos",
          ca.OP_TAN: "tan", ca.OP_ASIN: "asin", ca.OP_ACOS: "acos", ca.OP_ATAN: "atan", ca.OP_SINH: "sinh",
          ca.OP_COSH: "cosh", ca.OP_TANH: "tanh", ca.OP_ASINH: "asinh", ca.OP_ACOSH: "acosh",
          ca.OP_ATANH: "atanh", ca.OP_FLOOR: "floor", ca.OP_CEIL: "ceil", ca.OP_FABS: "fabs", ca.OP_ERF: "erf",
          ca.OP_LOG1P: "log1p", ca.OP_EXPM1: "expm1"}
_FUNCS2 = {ca.OP_POW: "pow", ca.OP_CONSTPOW: "pow", ca.OP_FMOD: "fmod", ca.OP_FMIN: "fmin", ca.OP_FMAX: "fmax",
           ca.OP_ATAN2: "atan2", ca.OP_COPYSIGN: "copysign", ca.OP_HYPOT: "hypot"}
_OP_NAMES = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}


def _literal(v: float) -> str:
    if math.isnan(v):
        return "(R(0.0)/R(0.0))"
    if math.isinf(v):
        return "HUGE_VAL" if v > 0 else "(-HUGE_VAL)"
    s = repr(float(v))
    if "e" not in s and "." not in s:
        s += ".0"
    return f"R({s})"


def body(f: ca.Function, inputs: list[str], outputs: list[str]) -> tuple[list[str], int]:
    """The statements of ``f`` in C, reading ``inputs[k][i]`` and writing ``outputs[k][i]``, with
    intermediates in ``w[0 .. n)``; returns the lines and ``n``."""
    lines = []
    n_w = int(f.sz_w())
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        ins = f.instruction_input(k)
        outs = f.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"w[{outs[0]}] = {inputs[ins[0]]}[{ins[1]}];")
        elif op == ca.OP_OUTPUT:
            lines.append(f"{outputs[outs[0]]}[{outs[1]}] = w[{ins[0]}];")
        elif op == ca.OP_CONST:
            lines.append(f"w[{outs[0]}] = {_literal(f.instruction_constant(k))};")
        elif op in _UNARY:
            lines.append(f"w[{outs[0]}] = {_UNARY[op].format(f'w[{ins[0]}]')};")
        elif op in _BINARY:
            lines.append(f"w[{outs[0]}] = {_BINARY[op].format(f'w[{ins[0]}]', f'w[{ins[1]}]')};")
        elif op in _FUNCS:
            lines.append(f"w[{outs[0]}] = M({_FUNCS[op]})(w[{ins[0]}]);")
        elif op in _FUNCS2:
            lines.append(f"w[{outs[0]}] = M({_FUNCS2[op]})(w[{ins[0]}], w[{ins[1]}]);")
        else:
            raise ValueError(f"no C for the CasADi operation {_OP_NAMES.get(op, op)}")
    return lines, max(n_w, 1)


def _doc_block(ports: list[Port], kind: str) -> list[str]:
    out = []
    for p in ports:
        shape = "x".join(str(s) for s in p.shape) or "1"
        out.append(f" *   {kind} {p.name} [{p.size}] ({shape}, row-major): {p.doc}")
    return out


def source(prefix: str, title: str, f: ca.Function, inputs: list[Port], outputs: list[Port],
           status_doc: str, provenance: str) -> tuple[str, str]:
    """The ``(header, source)`` text of ``int <prefix>(inputs..., outputs..., work)``.

    ``f`` maps the inputs' columns to the outputs' columns followed by one status entry (an
    integer value), which the function returns."""
    if not _C_IDENT.match(prefix):
        raise ValueError(f"prefix must be a C identifier, got {prefix!r}")
    names_in = [p.name for p in inputs]
    names_out = [p.name for p in outputs] + ["status"]
    lines, n_w = body(f, names_in, names_out)
    n_parts = max(1, -(-len(lines) // PART_SIZE))
    call_args = ", ".join([p.name for p in inputs + outputs] + ["work"])
    P = prefix.upper()
    args = ", ".join([f"const {prefix}_real *restrict {p.name}" for p in inputs]
                     + [f"{prefix}_real *restrict {p.name}" for p in outputs]
                     + [f"{prefix}_real *restrict work"])
    offsets, at = [], 0
    for p in inputs + outputs:
        offsets.append(at)
        at += p.size
    packed = ", ".join(f"memory + {o}" for o in offsets) + f", memory + {at}"
    names = [p.name for p in inputs + outputs]
    carry = None
    if "state" in names and "new_state" in names:
        i, o = names.index("state"), names.index("new_state")
        if (inputs + outputs)[i].size == (inputs + outputs)[o].size:
            carry = (offsets[i], offsets[o], (inputs + outputs)[i].size)
    sizes = [f"#define {P}_{p.name.upper()}_SIZE {p.size}" for p in inputs + outputs]
    header = "\n".join([
        f"/* {title}",
        " *",
        f" * Generated by homtrack from {provenance}; do not edit (regenerate with `homtrack export`).",
        " * C99, no dynamic memory, no recursion, no mutable globals; only <math.h>.",
        f" * Build in float with -D{P}_FLOAT (default: double).",
        " *",
        f" * int {prefix}(inputs..., outputs..., work): every array is {prefix}_real, row-major.",
        *_doc_block(inputs, "in "),
        *_doc_block(outputs, "out"),
        f" *   work [{P}_WORK_SIZE]: scratch owned by the caller, any contents; not kept between calls.",
        f" * Returns: {status_doc}",
        " */",
        f"#ifndef {P}_H",
        f"#define {P}_H",
        "",
        f"#ifdef {P}_FLOAT",
        f"typedef float {prefix}_real;",
        "#else",
        f"typedef double {prefix}_real;",
        "#endif",
        "",
        *sizes,
        f"#define {P}_WORK_SIZE {n_w}",
        "",
        "#ifdef __cplusplus",
        'extern "C" {',
        "#endif",
        f"int {prefix}({args});",
        f"/* The same with every array in one block, in the order above (inputs, outputs, work): one pointer",
        f" * for a foreign-function caller." + (" Then new_state is copied into state, so the block is ready"
                                              " for the next call. */" if carry else " */"),
        f"int {prefix}_packed({prefix}_real *memory);",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        f"#endif /* {P}_H */",
        "",
    ])
    src = "\n".join([
        f"/* {title}. Generated by homtrack from {provenance}; do not edit. */",
        f'#include "{prefix}.h"',
        "#include <math.h>",
        "",
        f"#ifdef {P}_FLOAT",
        "#define R(x) ((float)(x))",
        "#define M(fn) fn##f",
        "#else",
        "#define R(x) (x)",
        "#define M(fn) fn",
        "#endif",
        f"typedef {prefix}_real homtrack_real;",
        "",
        *_parts(prefix, args, [p.name for p in inputs + outputs], lines),
        f"int {prefix}({args}) {{",
        f"  {prefix}_real status[1];",
        *(f"  {prefix}_part{k}({call_args}, status);" for k in range(n_parts)),
        f"  return (int)status[0];",
        "}",
        "",
        f"int {prefix}_packed({prefix}_real *memory) {{",
        *([f"  int k, status = {prefix}({packed});",
           f"  for (k = 0; k < {carry[2]}; ++k) memory[{carry[0]} + k] = memory[{carry[1]} + k];",
           "  return status;"] if carry else [f"  return {prefix}({packed});"]),
        "}",
        "",
    ])
    return header, src


PART_SIZE = 1500
"""Statements per C function: a compiler's time grows faster than linearly with a function's
size, so a long export is a sequence of parts sharing the work array (its intermediates live
there anyway), which costs a call per part."""


def _parts(prefix: str, args: str, names: list[str], lines: list[str]) -> list[str]:
    out = []
    for k in range(max(1, -(-len(lines) // PART_SIZE))):
        chunk = lines[k * PART_SIZE : (k + 1) * PART_SIZE]
        out += [f"static void {prefix}_part{k}({args}, {prefix}_real *restrict status) {{",
                f"  {prefix}_real *restrict w = work;",
                # each part reads and writes only some arrays; the rest are named to keep -Wextra quiet
                *(f"  (void){n};" for n in names + ["status"]),
                *("  " + line for line in chunk),
                "}",
                ""]
    return out
