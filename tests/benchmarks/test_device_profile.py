"""Device time by named scope: HLO parsing, scope attribution, and the trainer's stage names."""

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import device_profile as profiling
from dcnjax.rl import trainer


def scoped(x):
    """A matmul (O(n³)) under one scope and a row update (O(n)) under the other, about a thousand
    times apart on CPU at any compile flags. Neither scope ends in an elementwise op that XLA
    could fuse into the other scope's fusion (which is named after its root: a ``tanh`` after the
    matmul, fused with an elementwise ``light`` op, was timed as ``light``), and the light scope
    does no O(n²) elementwise work, which LLVM at -O0 (the test run's flags) makes as dear as the
    matmul."""
    def body(c, _):
        with jax.named_scope("heavy"):
            c = c @ c  # O(n³)
        with jax.named_scope("light"):
            c = c.at[0].add(1.0)  # O(n); keeps the entries away from underflow (max ≈ 39 after 4)
        return c, None

    return jax.lax.scan(body, x, None, length=4)[0]


def test_profile_attributes_time_to_the_scope_that_did_the_work():
    x = jnp.full((384, 384), 1e-3)
    compiled = jax.jit(scoped).lower(x).compile()
    compiled(x)
    out, prof = profiling.profile(compiled, x, scopes=("heavy", "light", "absent"))
    np.testing.assert_array_equal(out, compiled(x))  # the profiled call computes the same
    assert prof.by_scope["heavy"] > 10 * prof.by_scope["light"] > 0
    assert prof.by_scope["absent"] == 0.0  # negative control: a scope no op is under
    assert prof.device_s > 0 and prof.wall_s > 0
    assert np.isclose(sum(o.seconds for o in prof.ops), prof.device_s)  # every op counted once
    top = prof.ops[0]
    assert top.scope == "heavy" and "heavy" in top.op_name and top.count >= 4
    assert [o.seconds for o in prof.ops] == sorted((o.seconds for o in prof.ops), reverse=True)
    assert not {o.name for o in prof.ops} & {n for n, (code, _) in profiling.instructions(compiled.as_text()).items()
                                            if code in profiling.CONTROL_FLOW}


def test_instructions_and_scopes():
    hlo = """HloModule jit_f, entry_computation_layout={()->f32[]}

%body (p: (s32[], f32[4])) -> (s32[], f32[4]) {
  %p = (s32[], f32[4]) parameter(0)
  %a = f32[4]{0} add(%x, %x), metadata={op_name="jit(f)/while/body/outer/inner/add"}
  %b = f32[4]{0} multiply(%x, %x), metadata={op_name="jit(f)/while/body/outer/mul"}
  %i = s32[] add(%j, %k), metadata={op_name="jit(f)/add"}
  %copy.3 = f32[4]{0} copy(%b)
  ROOT %t = (s32[], f32[4]) tuple(%i, %copy.3)
}

ENTRY %main () -> f32[] {
  %w = (s32[], f32[4]) while(%init), condition=%cond, body=%body, metadata={op_name="jit(f)/while"}
}
"""
    table = profiling.instructions(hlo)
    assert table["a"] == ("add", "jit(f)/while/body/outer/inner/add")
    assert table["w"] == ("while", "jit(f)/while")
    assert table["t"][0] == "tuple" and table["p"][0] == "parameter"
    # no metadata: the stack most of its computation shares (not pulled out by the stray %i)
    assert table["copy.3"] == ("copy", "jit(f)/while/body/outer")
    assert profiling.scope_of(table["a"][1], ("outer", "inner")) == "inner"  # innermost wins
    assert profiling.scope_of(table["b"][1], ("outer", "inner")) == "outer"
    assert profiling.scope_of(table["i"][1], ("outer", "inner")) == "other"


def test_every_trainer_stage_is_a_scope_of_the_compiled_program(fast_config):
    """Renaming a stage's named_scope (or losing it in a refactor) breaks the profile table."""
    compiled = jax.jit(trainer.make_train(fast_config)).lower(jax.random.PRNGKey(0)).compile()
    scopes = {profiling.scope_of(op_name, trainer.STAGES) for _, op_name in profiling.instructions(compiled.as_text()).values()}
    assert set(trainer.STAGES) <= scopes


def test_attribute_maps_kernel_names_skips_control_flow_and_keeps_unnamed_time_apart():
    table = {
        "fusion.1": ("fusion", "jit(f)/outer/inner/add"),
        "loop_fusion.2": ("fusion", "jit(f)/outer/mul"),
        "while.3": ("while", "jit(f)/outer/while"),
        "copy.4": ("copy", "jit(f)"),
    }
    totals = {"fusion.1": 4e9, "loop_fusion_2": 2e9, "while.3": 9e9, "copy.4": 1e9, "command_buffer_7": 3e9}
    counts = {"fusion.1": 4, "loop_fusion_2": 2, "while.3": 1, "copy.4": 1, "command_buffer_7": 30}
    by_scope, ops = profiling.attribute(totals, counts, table, ("outer", "inner"))
    assert by_scope == {"outer": 2.0, "inner": 4.0, "other": 1.0, "unnamed": 3.0}  # the while's 9 s: not counted
    assert [o.name for o in ops] == ["fusion.1", "command_buffer_7", "loop_fusion_2", "copy.4"]
    assert ops[2].op_name == "jit(f)/outer/mul"  # found by its kernel name
    assert ops[1] == profiling.Op("command_buffer_7", "unnamed", "", 3.0, 30)
