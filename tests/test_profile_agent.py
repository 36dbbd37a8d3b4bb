"""experiments.profile_agent's parsing of the compiled HLO and of the profiler's trace."""

import gzip
import json

import pytest

from experiments.profile_agent import group, op_names, trace_op_times

PREFIX = "jit(run)/while/body/closed_call/"


@pytest.mark.parametrize(
    "op_name, depth, expected",
    [
        ("transpose(jvp(AttentionActor))/fusion/block_0/ff_in/dot_general", 3, "backward: AttentionActor/fusion/block_0"),
        ("transpose(jvp(AttentionActor))/fusion/block_0/ff_in/dot_general", 4, "backward: AttentionActor/fusion/block_0/ff_in"),
        ("jvp(AttentionCritic.features)/fusion/block_0/reduce_max", 4, "forward (grad): AttentionCritic.features/fusion/block_0"),
        ("AttentionActor/head/Dense_1/dot_general", 2, "forward (no grad): AttentionActor/head"),
        ("transpose(jvp(ConcatCritic.value))/mlp/Dense_0/dot_general", 4, "backward: ConcatCritic.value/mlp/Dense_0"),
        ("add", 4, "outside the networks: add"),
        ("mul_add/mul", 4, "outside the networks: mul_add"),
    ],
)
def test_group_names_the_pass_and_the_module_path(op_name, depth, expected):
    assert group(PREFIX + op_name, depth) == expected


def test_op_names_reads_each_instructions_metadata():
    hlo = (
        "HloModule m\n\n%fused_computation.1 (p: f32[2]) -> f32[2] {\n"
        '  %ynn_fusion.44 = f32[2304,64]{1,0} fusion(%a, %b), kind=kCustom, calls=%fused_computation.44, '
        'metadata={op_name="jit(run)/while/body/closed_call/AttentionActor/fusion/block_0/dot_general" '
        "stack_frame_id=1}\n"
        '  ROOT %copy.3 = f32[2]{0} copy(%p), metadata={op_name="jit(run)/add"}\n'
        "  %constant.1 = f32[] constant(0)\n}\n"
    )
    assert op_names(hlo) == {
        "ynn_fusion.44": "jit(run)/while/body/closed_call/AttentionActor/fusion/block_0/dot_general",
        "copy.3": "jit(run)/add",
    }


def test_trace_op_times_sums_the_complete_events_of_each_name(tmp_path):
    events = [
        {"ph": "X", "name": "ynn_fusion.44", "dur": 12.5},
        {"ph": "X", "name": "ynn_fusion.44", "dur": 7.5},
        {"ph": "X", "name": "copy.3", "dur": 1.0},
        {"ph": "B", "name": "copy.3"},
    ]
    folder = tmp_path / "plugins" / "profile" / "run"
    folder.mkdir(parents=True)
    with gzip.open(folder / "host.perfetto_trace.json.gz", "wt") as f:
        json.dump({"traceEvents": events}, f)
    assert trace_op_times(str(tmp_path)) == {"ynn_fusion.44": 20.0, "copy.3": 1.0}
    with pytest.raises(FileNotFoundError, match="no perfetto trace"):
        trace_op_times(str(tmp_path / "plugins" / "profile" / "none"))
