"""experiments/program_identity.py: a program's canonical form ignores how JAX names and shares its
private functions, and nothing else (the check of issue 51 and every refactor since)."""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "experiments"))
import program_identity as pid  # noqa: E402

MODULE = """module @jit_f {{
  func.func public @main(%arg0: tensor<i32>) -> (tensor<i32>) {{
    %0 = call @{a}(%arg0) : (tensor<i32>) -> tensor<i32>
    %1 = call @{b}(%0) : (tensor<i32>) -> tensor<i32>
    return %1 : tensor<i32>
  }}
{defs}}}
"""
DEF = """  func.func private @{name}(%arg0: tensor<i32>) -> tensor<i32> {{
    %0 = stablehlo.{op} %arg0, %arg0 : tensor<i32>
    return %0 : tensor<i32>
  }}
"""


def module(a, b, defs):
    return MODULE.format(a=a, b=b, defs="".join(DEF.format(name=n, op=op) for n, op in defs))


def test_two_copies_of_a_function_and_one_shared_are_the_same_program():
    shared = module("_where", "_where", [("_where", "add")])
    copied = module("_where", "_where_82", [("_where", "add"), ("_where_82", "add")])
    assert shared != copied and pid.canonical(shared) == pid.canonical(copied)


def test_an_op_changed_in_a_private_function_or_the_call_order_changed_is_another_program():
    base = module("f", "g", [("f", "add"), ("g", "multiply")])
    assert pid.canonical(base) != pid.canonical(module("f", "g", [("f", "add"), ("g", "subtract")]))
    assert pid.canonical(base) != pid.canonical(module("g", "f", [("f", "add"), ("g", "multiply")]))


def test_a_real_lowering_with_a_helper_met_twice_is_canonical_and_stable():
    f = lambda x: jnp.where(x > 0, x, 0) + jnp.where(x < 1, x, 1).sum()
    text = jax.jit(f).lower(jnp.ones((3,), jnp.int32)).as_text(debug_info=False)
    assert pid.canonical(text) == pid.canonical(text.replace("@_where", "@_where_7"))
    assert pid.digests(text)["text"] == pid.digests(text)["text"]
