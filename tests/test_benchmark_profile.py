"""benchmarks/profile.py: the phase timer adds up and leaves torch and the agent as it found them."""

from __future__ import annotations

import torch

from benchmarks.profile import PHASES, PhaseTimer, build, instrumented, profile_case


def test_instrumentation_is_undone() -> None:
    agent, env = build("dqn", "CartPole-v1", {"hidden": (16,), "batch_size": 8}, fill=50)
    originals = (torch.Tensor.backward, torch.autograd.grad, torch.nn.utils.clip_grad_norm_)
    with instrumented(agent, PhaseTimer()):
        assert torch.Tensor.backward is not originals[0]
        assert "sample" in vars(agent.buffer)
    assert (torch.Tensor.backward, torch.autograd.grad, torch.nn.utils.clip_grad_norm_) == originals
    assert "sample" not in vars(agent.buffer) and "forward" not in vars(agent.q)
    import rlcourse.common.networks
    import rlcourse.dqn

    assert rlcourse.dqn.adam_step is rlcourse.common.networks.adam_step
    assert "clip_grad_norm_" not in vars(agent.flat)
    env.close()


def test_phases_add_up_to_the_update() -> None:
    ms = profile_case("dqn", "CartPole-v1", {"hidden": (16,), "batch_size": 8}, updates=40)
    timed = [ms[p] for p in PHASES if p != "other"]
    assert all(t > 0 for t in timed)  # DQN goes through every phase (Polyak target every step)
    assert ms["total"] >= sum(timed) > 0.5 * ms["total"]
    assert abs(sum(ms[p] for p in PHASES) - ms["total"]) < 1e-9
    assert ms["env step"] > 0 and ms["updates per env step"] == 1.0
