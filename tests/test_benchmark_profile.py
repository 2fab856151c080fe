"""benchmarks/profile.py: the phase timer adds up and leaves torch and the agent as it found them."""

from __future__ import annotations

from types import SimpleNamespace

import torch

import benchmarks.profile
from benchmarks.profile import PHASES, PhaseTimer, build, instrumented, profile_case


def test_instrumentation_is_undone() -> None:
    import rlcourse.dqn
    import rlcourse.td3

    agent, env = build("dqn", "CartPole-v1", {"hidden": (16,), "batch_size": 8}, fill=50)
    originals = (torch.Tensor.backward, torch.autograd.grad, torch.nn.utils.clip_grad_norm_, rlcourse.dqn.soft_update)
    with instrumented(agent, PhaseTimer()):
        assert torch.Tensor.backward is not originals[0] and rlcourse.dqn.soft_update is not originals[3]
        assert "sample" in vars(agent.buffer)
        assert "forward" in vars(agent.q) and "forward" in vars(agent.q_target) and "step" in vars(agent.optimizer)
    assert (torch.Tensor.backward, torch.autograd.grad, torch.nn.utils.clip_grad_norm_,
            rlcourse.dqn.soft_update) == originals
    assert "sample" not in vars(agent.buffer) and "forward" not in vars(agent.q)
    assert "forward" not in vars(agent.q_target) and "step" not in vars(agent.optimizer)
    assert "gradient_step" not in vars(agent)
    env.close()
    # TD3's networks (an EnsembleMLP for the critics) and the soft_update_fn it holds likewise.
    agent, env = build("td3", "Pendulum-v1", {"hidden": (16, 16), "batch_size": 8}, fill=50)
    nets = (agent.actor, agent.critic, agent.actor_target, agent.critic_target)
    with instrumented(agent, PhaseTimer()):
        assert all("forward" in vars(net) for net in nets)
        assert agent.soft_update_fn is not rlcourse.td3.soft_update
    assert not any("forward" in vars(net) for net in nets)
    assert agent.soft_update_fn is rlcourse.td3.soft_update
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
    # One torch thread, as the benchmark runs: on a loaded machine a second thread's waits
    # would make the small tensor operations of "other" most of the update.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        ms = profile_case("dqn", "CartPole-v1", {"hidden": (16,), "batch_size": 8}, updates=40)
    finally:
        torch.set_num_threads(threads)
    timed = [ms[p] for p in PHASES if p != "other"]
    assert all(t > 0 for t in timed)  # DQN goes through every phase (a Polyak step per gradient step)
    # The timed phases are a large part of the update; the rest (targets, the loss,
    # conversions) is "other", a bigger share on a busy machine.
    assert ms["total"] >= sum(timed) > 0.25 * ms["total"]
    assert abs(sum(ms[p] for p in PHASES) - ms["total"]) < 1e-9
    # The defaults: a gradient step every 4 env steps.
    assert ms["env step"] > 0 and ms["updates per env step"] == 0.25
    assert ms["flops"] > 0


def test_td3_and_sac_profiles_time_their_adam_and_polyak_steps() -> None:
    agent, env = build("td3", "Pendulum-v1", {"hidden": (16, 16), "batch_size": 8, "policy_delay": 1}, fill=50)
    agent.gradient_step()  # the first Adam steps create their state through optimizer.step()
    timer = PhaseTimer()
    with instrumented(agent, timer):
        for _ in range(3):
            agent.gradient_step()
    assert timer.calls["optimizer steps"] == 6  # critic and actor, each optimizer's step()
    assert timer.calls["target update"] == 6  # soft_update_fn for the critics' target and the actor's
    assert timer.calls["backward"] == 6 and timer.calls["gradient clipping"] == 0  # TD3 does not clip
    assert timer.calls["replay sampling"] == 3 and timer.seconds["forward passes"] > 0
    env.close()
    # SAC calls its module's soft_update once per update, and steps three optimizers (α's too).
    agent, env = build("sac", "Pendulum-v1", {"hidden": (16, 16), "batch_size": 8}, fill=50)
    agent.gradient_step()
    timer = PhaseTimer()
    with instrumented(agent, timer):
        for _ in range(3):
            agent.gradient_step()
    assert timer.calls["optimizer steps"] == 9 and timer.calls["target update"] == 3
    assert timer.calls["backward"] == 9
    env.close()


def test_cases_end_each_algorithm_at_sb3s_size_and_the_floor_regime_follows_the_numbers() -> None:
    from benchmarks.profile import CASES, SB3_SIZE, floor_regime

    # The floor's verdict reads each algorithm's last row: SB3's net and batch.
    last = {algo: overrides for _, algo, _, overrides in CASES}
    assert last["td3"] == SB3_SIZE and last["sac"] == SB3_SIZE and last["dqn"]["hidden"] == (256, 256)
    assert CASES[0][1:] == ("dqn", "CartPole-v1", {})  # DQN's defaults first: the sentence on its shares
    # Near the floor the products are the time; far from it, the rest is named with Adam's share.
    shares = {"td3": {"optimizer steps": 20.2}, "sac": {"optimizer steps": 15.0}}
    near = floor_regime({"td3": 1.25, "sac": 1.6}, shares)
    assert near == (": at the floor's rate the products would be 80% (TD3) and 62% (SAC) of an update, so they are "
                    "most of the time.")
    text = floor_regime({"td3": 2.5, "sac": 1.9}, shares)
    assert text.startswith(": at the floor's rate the products would be 40% (TD3) and 53% (SAC) of an update. The")
    assert text.endswith("(20% of TD3's update and 15% of SAC's here).")
