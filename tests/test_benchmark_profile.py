"""benchmarks/profile.py: the phase timer adds up and leaves torch and the agent as it found them."""

from __future__ import annotations

from types import SimpleNamespace

import torch

import benchmarks.profile
from benchmarks.profile import PHASES, PhaseTimer, build, instrumented, profile_case


def test_instrumentation_is_undone() -> None:
    agent, env = build("dqn", "CartPole-v1", {"hidden": (16,), "batch_size": 8}, fill=50)
    originals = (torch.Tensor.backward, torch.autograd.grad, torch.nn.utils.clip_grad_norm_)
    with instrumented(agent, PhaseTimer()):
        assert torch.Tensor.backward is not originals[0]
        assert "sample" in vars(agent.buffer) and "backward" in vars(agent.backprop)
    assert (torch.Tensor.backward, torch.autograd.grad, torch.nn.utils.clip_grad_norm_) == originals
    assert "sample" not in vars(agent.buffer) and "forward" not in vars(agent.q)
    assert "clip_grad_norm_" not in vars(agent.flat)
    assert "forward" not in vars(agent.backprop) and "backward" not in vars(agent.target_forward)
    env.close()
    # TD3's critics (EnsembleBackprop) likewise.
    agent, env = build("td3", "Pendulum-v1", {"hidden": (16, 16), "batch_size": 8}, fill=50)
    with instrumented(agent, PhaseTimer()):
        assert {"forward", "backward", "input_grad"} <= set(vars(agent.backprop))
        assert "backward" in vars(agent.actor_backprop)
    assert not {"forward", "backward", "input_grad"} & set(vars(agent.backprop))
    assert "backward" not in vars(agent.actor_backprop)
    env.close()


def test_a_call_inside_its_own_phase_counts_once(monkeypatch) -> None:
    # A clock moved by hand: the inner call takes 2 s, the outer 1 s more.
    clock = [0.0]
    monkeypatch.setattr(benchmarks.profile, "time", SimpleNamespace(perf_counter=lambda: clock[0]))

    def advance(seconds):
        clock[0] += seconds

    timer = PhaseTimer()
    inner = timer.wrap("backward", lambda: advance(2.0))
    outer = timer.wrap("backward", lambda: (inner(), advance(1.0)))
    outer()
    # One call of 3 s; counting the inner call too would give 2 calls and 5 s.
    assert timer.calls["backward"] == 1 and timer.seconds["backward"] == 3.0
    inner()  # on its own it is a call of its own
    assert timer.calls["backward"] == 2 and timer.seconds["backward"] == 5.0


def test_phases_add_up_to_the_update() -> None:
    ms = profile_case("dqn", "CartPole-v1", {"hidden": (16,), "batch_size": 8}, updates=40)
    timed = [ms[p] for p in PHASES if p != "other"]
    assert all(t > 0 for t in timed)  # DQN goes through every phase (Polyak target every step)
    # The timed phases are a large part of the update; the rest (targets, the loss and its
    # gradient, conversions) is "other", a bigger share with backward="manual" and on a busy machine.
    assert ms["total"] >= sum(timed) > 0.25 * ms["total"]
    assert abs(sum(ms[p] for p in PHASES) - ms["total"]) < 1e-9
    assert ms["env step"] > 0 and ms["updates per env step"] == 1.0


def test_td3_profile_times_its_adam_steps_and_keeps_the_flat_polyak_path() -> None:
    import rlcourse.common.continuous
    import rlcourse.td3

    agent, env = build("td3", "Pendulum-v1", {"hidden": (16, 16), "batch_size": 8, "policy_delay": 1}, fill=50)
    agent._gradient_step()  # the first Adam steps create their state through optimizer.step()
    timer = PhaseTimer()
    with instrumented(agent, timer):
        # the agent's function is still the module's, so the update takes training's path
        assert agent.soft_update_fn is rlcourse.td3.soft_update
        for _ in range(3):
            agent._gradient_step()
    assert timer.calls["optimizer steps"] == 6  # critic and actor, each optimizer's step()
    assert timer.calls["target update"] == 3  # one flat call per update, not two per network
    assert rlcourse.td3.soft_update is rlcourse.common.networks.soft_update
    assert agent.soft_update_fn is rlcourse.td3.soft_update
    env.close()


def test_manual_vs_autograd_sentence_pairs_rows_that_differ_in_backward_only() -> None:
    from benchmarks.profile import CASES, MANUAL_PAIRS, bf16_sentence, floor_regime, manual_vs_autograd

    by_label = {case[0]: case for case in CASES}
    for manual, auto, _ in MANUAL_PAIRS:
        assert by_label[manual][3].get("backward", "manual") == "manual" and by_label[auto][3]["backward"] == "autograd"
        assert {k: v for k, v in by_label[auto][3].items() if k != "backward"} == by_label[manual][3]
        assert by_label[manual][1] == by_label[auto][1]
    # The default row is each algorithm's last (the floor's verdict reads the last).
    last = {algo: label for label, algo, *_ in CASES}
    assert last["td3"] == MANUAL_PAIRS[1][0] and last["sac"] == MANUAL_PAIRS[2][0]
    text = manual_vs_autograd({MANUAL_PAIRS[0][0]: 0.8, MANUAL_PAIRS[0][1]: 1.2, MANUAL_PAIRS[1][0]: 4.0,
                               MANUAL_PAIRS[1][1]: 4.4})
    assert "takes DQN FAST from 1.200 ms to 0.800 ms (1.50×); TD3 at SB3's size from 4.400 ms to 4.000 ms (1.10×):" \
        in text
    assert "SAC at" not in text  # not measured: no clause
    assert manual_vs_autograd({MANUAL_PAIRS[0][0]: 0.8}) == ""
    assert "ran 19× slower than fp32" in bf16_sentence(19.0)
    assert "ran 4.0× faster than fp32" in bf16_sentence(0.25)
    # Near the floor the products are the time; far from it, the rest is named with Adam's share.
    shares = {"td3": {"optimizer steps": 20.2}, "sac": {"optimizer steps": 15.0}}
    near = floor_regime({"td3": 1.25, "sac": 1.6}, shares)
    assert near == (": at the floor's rate the products would be 80% (TD3) and 62% (SAC) of an update, so they are "
                    "most of the time.")
    text = floor_regime({"td3": 2.5, "sac": 1.9}, shares)
    assert text.startswith(": at the floor's rate the products would be 40% (TD3) and 53% (SAC) of an update. The")
    assert text.endswith("(20% of TD3's update and 15% of SAC's here).")
