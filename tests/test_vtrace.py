"""V-trace against a slow loop written from the double sum of Espeholt et al. (2018), eq. 1."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import torch

from rlcourse.impala import importance_weights, vtrace


def slow_vtrace(log_mu, log_pi, rewards, discounts, values, bootstrap, clip_rho, clip_pg_rho, lam, clip_c=1.0):
    """v_s = V(x_s) + Σ_{t≥s} (Π_{k=s}^{t−1} γ_k) (Π_{i=s}^{t−1} c_i) δ_t, one sum per s, in float64."""
    T, B = values.shape
    ratio = np.exp(log_pi - log_mu)
    rho = np.minimum(clip_rho, ratio)
    c = lam * np.minimum(clip_c, ratio)
    v_ext = np.concatenate([values, bootstrap[None]], 0)
    vs = np.zeros((T, B))
    for b in range(B):
        for s in range(T):
            total = 0.0
            for t in range(s, T):
                weight = 1.0
                for i in range(s, t):
                    weight *= discounts[i, b] * c[i, b]
                delta = rho[t, b] * (rewards[t, b] + discounts[t, b] * v_ext[t + 1, b] - v_ext[t, b])
                total += weight * delta
            vs[s, b] = values[s, b] + total
    vs_ext = np.concatenate([vs, bootstrap[None]], 0)
    adv = np.minimum(clip_pg_rho, ratio) * (rewards + discounts * vs_ext[1:] - values)
    return vs, adv


def random_trace(seed, T=9, B=4, terminations=True):
    rng = np.random.default_rng(seed)
    log_mu = rng.normal(size=(T, B))
    log_pi = log_mu + rng.uniform(-2.5, 2.5, size=(T, B))  # ratios from e^-2.5 to e^2.5: both clips bite
    rewards = rng.normal(size=(T, B))
    done = rng.random((T, B)) < 0.2 if terminations else np.zeros((T, B), bool)
    discounts = 0.9 * (1.0 - done)
    values = rng.normal(size=(T, B))
    bootstrap = rng.normal(size=B)
    return log_mu, log_pi, rewards, discounts, values, bootstrap


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("clip_rho,clip_pg_rho,lam,clip_c", [(1.0, 1.0, 1.0, 1.0), (1.0, 2.0, 0.9, 1.0),
                                                             (0.5, 1.5, 0.6, 1.0), (3.0, 1.0, 1.0, 1.0),
                                                             (1.0, 1.0, 1.0, 0.5), (2.0, 1.0, 0.9, 2.0)])
def test_matches_the_double_sum(seed, clip_rho, clip_pg_rho, lam, clip_c):
    log_mu, log_pi, rewards, discounts, values, bootstrap = random_trace(seed)
    ratio = np.exp(log_pi - log_mu)
    assert (ratio > max(clip_rho, clip_pg_rho, clip_c)).any() and (ratio < min(clip_rho, clip_pg_rho, clip_c)).any()
    assert (discounts == 0).any()  # terminations inside the trace
    vs, adv = vtrace(log_mu, log_pi, rewards, discounts, values, bootstrap, clip_rho, clip_pg_rho, lam, clip_c)
    want_vs, want_adv = slow_vtrace(log_mu, log_pi, rewards, discounts, values, bootstrap, clip_rho,
                                    clip_pg_rho, lam, clip_c)
    assert vs.shape == adv.shape == (9, 4)
    np.testing.assert_allclose(vs.numpy(), want_vs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(adv.numpy(), want_adv, rtol=1e-5, atol=1e-5)
    if clip_c != 1.0:  # the case tells c̄ apart: a vtrace that ignored it would fail above
        other_vs, _ = slow_vtrace(log_mu, log_pi, rewards, discounts, values, bootstrap, clip_rho, clip_pg_rho, lam)
        assert np.abs(other_vs - want_vs).max() > 1e-2


def test_on_policy_is_the_n_step_bootstrapped_return():
    log_mu, _, rewards, discounts, values, bootstrap = random_trace(7)
    vs, adv = vtrace(log_mu, log_mu, rewards, discounts, values, bootstrap)
    T = rewards.shape[0]
    returns = np.zeros_like(rewards)
    acc = bootstrap.copy()
    for t in range(T - 1, -1, -1):
        acc = rewards[t] + discounts[t] * acc  # Σ discounted rewards, then γ^n V(x_T), cut at terminations
        returns[t] = acc
    np.testing.assert_allclose(vs.numpy(), returns, rtol=1e-5, atol=1e-5)
    next_returns = np.concatenate([returns[1:], bootstrap[None]])
    np.testing.assert_allclose(adv.numpy(), rewards + discounts * next_returns - values, rtol=1e-5, atol=1e-5)


def test_a_trace_holding_two_episodes_equals_the_two_computed_apart():
    log_mu, log_pi, rewards, discounts, values, _ = random_trace(3, T=10, B=1, terminations=False)
    discounts[5] = 0.0  # episode 1 ends at step 5 (terminal); episode 2 is steps 6-9
    bootstrap = np.array([0.7])
    vs, adv = vtrace(log_mu, log_pi, rewards, discounts, values, bootstrap, 1.0, 1.0, 0.95)
    first = vtrace(log_mu[:6], log_pi[:6], rewards[:6], discounts[:6], values[:6], np.array([123.0]), 1.0, 1.0, 0.95)
    second = vtrace(log_mu[6:], log_pi[6:], rewards[6:], discounts[6:], values[6:], bootstrap, 1.0, 1.0, 0.95)
    np.testing.assert_allclose(vs.numpy(), np.concatenate([first[0], second[0]]), rtol=1e-6)
    np.testing.assert_allclose(adv.numpy(), np.concatenate([first[1], second[1]]), rtol=1e-6)


def test_no_gradient_and_clear_errors():
    values = torch.zeros(3, 2, requires_grad=True)
    vs, adv = vtrace(torch.zeros(3, 2), torch.zeros(3, 2), torch.ones(3, 2), torch.full((3, 2), 0.9), values,
                     torch.zeros(2))
    assert not vs.requires_grad and not adv.requires_grad
    with pytest.raises(ValueError, match=r"time-major \[T, B\]"):
        vtrace(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(3))
    with pytest.raises(ValueError, match="lam"):
        vtrace(*random_trace(0), lam=1.5)
    w = importance_weights(np.log([0.5, 0.5]), np.log([0.25, 1.0]), clip=1.0)
    np.testing.assert_allclose(w.numpy(), [0.5, 1.0])


# --- the IMPALA agent (local processes) ----------------------------------------------------


def _collect_unrolls(n_unrolls, env_id="CartPole-v1", num_envs=3, unroll_length=7, seed=0):
    """Run the actor loop in this process (a thread-free fake queue stops it) and return
    what it sent, with the policy it acted with."""
    import multiprocessing as mp
    import threading

    from rlcourse.impala import _actor_main, _networks

    torch.manual_seed(seed)
    policy, _ = _networks(4, 2, (16,))
    shared = {k: v.clone() for k, v in policy.state_dict().items()}
    stop, sent = threading.Event(), []

    class Queue:
        def put(self, item, timeout=None):
            sent.append(item)
            if len(sent) == n_unrolls:
                stop.set()

    _actor_main(0, env_id, (16,), unroll_length, num_envs, seed, shared, mp.Value("l", 5, lock=False), Queue(), stop)
    return sent, policy


def test_an_actor_steps_its_envs_in_lock_step_and_records_what_the_learner_needs():
    import gymnasium as gym

    gym.register("ShortCartPole-v0", entry_point="gymnasium.envs.classic_control:CartPoleEnv", max_episode_steps=4)
    sent, policy = _collect_unrolls(3, env_id="ShortCartPole-v0")
    T, E = 7, 3
    for item in sent:
        assert item["obs"].shape == (T + 1, E, 4) and item["actions"].shape == (T, E) and item["version"] == 5
        # μ(a|x) sent is the acting policy's probability of the action taken.
        logits = policy(torch.as_tensor(item["obs"][:-1]))
        expected = torch.distributions.Categorical(logits=logits).log_prob(torch.as_tensor(item["actions"]))
        np.testing.assert_allclose(item["log_probs"], expected.detach().numpy(), atol=1e-5)
        # Within an episode the next observation is the next row; after a truncation (every
        # 4 steps here, CartPole rarely falls that fast) the real last state is in final_obs.
        ended = item["terminated"] | item["truncated"]
        assert item["truncated"].any()
        for t, e in zip(*np.nonzero(item["truncated"] & ~item["terminated"]), strict=True):
            assert np.abs(item["final_obs"][t, e]).sum() > 0
            assert not np.allclose(item["final_obs"][t, e], item["obs"][t + 1, e])
        assert not np.any(item["final_obs"][~ended])
    lengths = [length for item in sent for _, length in item["episodes"]]
    assert sum(item["truncated"].sum() + item["terminated"].sum() for item in sent) == len(lengths)
    assert all(1 <= n <= 4 for n in lengths)
    # One seed, one stream: the same weights and actor seed send the same unrolls.
    again, _ = _collect_unrolls(3, env_id="ShortCartPole-v0")
    for a, b in zip(sent, again, strict=True):
        np.testing.assert_array_equal(a["actions"], b["actions"])
        np.testing.assert_array_equal(a["obs"], b["obs"])


@pytest.mark.parametrize("correction", [True, False])
def test_the_learner_calls_the_plugged_in_vtrace_with_or_without_the_correction(correction):
    import gymnasium as gym

    from rlcourse.impala import IMPALAConfig, IMPALALearner

    calls = []

    def spy_vtrace(behaviour_log_probs, target_log_probs, *args):
        calls.append((behaviour_log_probs.clone(), target_log_probs.clone()))
        return vtrace(behaviour_log_probs, target_log_probs, *args)

    env = gym.make("CartPole-v1")
    config = IMPALAConfig(envs_per_actor=3, batch_size=6, off_policy_correction=correction)
    learner = IMPALALearner(env.observation_space, env.action_space, config, 10_000, 0, vtrace_fn=spy_vtrace)
    sent, _ = _collect_unrolls(2)
    before = [p.detach().clone() for p in learner.params]
    learner.update(sent, 100)
    assert len(calls) == 1
    behaviour, target = calls[0]
    assert behaviour.shape == (7, 6)  # two sends of 3 unrolls joined along B
    sent_mu = torch.as_tensor(np.concatenate([u["log_probs"] for u in sent], axis=1))
    if correction:
        torch.testing.assert_close(behaviour, sent_mu)  # the actors' μ, which differs from π
        assert not torch.allclose(behaviour, target)
    else:
        torch.testing.assert_close(behaviour, target)  # μ taken to be π: every weight is 1
    assert any(not torch.equal(a, b) for a, b in zip(before, learner.params, strict=True))


def test_the_learner_passes_its_clips_and_lambda_to_vtrace():
    import gymnasium as gym

    from rlcourse.impala import IMPALAConfig, IMPALALearner

    calls = []

    def spy_vtrace(*args, **kwargs):
        calls.append((args[6:], kwargs))
        return vtrace(*args, **kwargs)

    env = gym.make("CartPole-v1")
    sent, _ = _collect_unrolls(2)
    for clip_c in (1.0, 0.5, 2.0):
        config = IMPALAConfig(envs_per_actor=3, batch_size=6, clip_rho=1.5, clip_pg_rho=0.8, vtrace_lambda=0.9,
                              clip_c=clip_c)
        learner = IMPALALearner(env.observation_space, env.action_space, config, 10_000, 0, vtrace_fn=spy_vtrace)
        learner.update(sent, 100)
        assert calls[-1] == ((1.5, 0.8, 0.9, clip_c), {})  # ρ̄, ρ̄_pg, λ and c̄ in the reference's order


def test_impala_loss_by_hand_and_the_learner_trains_on_the_plugged_in_loss():
    import gymnasium as gym

    from rlcourse.impala import IMPALAConfig, IMPALALearner, impala_loss

    # [T=1, B=2] by hand: −mean(logπ·A) + c_v·½·mean((v_s − V)²) − c_e·mean(H).
    logp = torch.tensor([[-0.5, -1.0]], requires_grad=True)
    entropy, values = torch.tensor([[0.6, 0.4]]), torch.tensor([[1.0, 2.0]], requires_grad=True)
    vs, adv = torch.tensor([[2.0, 2.0]], requires_grad=True), torch.tensor([[1.0, -2.0]], requires_grad=True)
    loss = impala_loss(logp, entropy, values, vs, adv, value_coef=0.5, entropy_coef=0.1)
    want = -(-0.5 * 1.0 + -1.0 * -2.0) / 2 + 0.5 * 0.5 * (1.0 + 0.0) / 2 - 0.1 * 0.5
    assert float(loss.detach()) == pytest.approx(want)
    loss.backward()
    assert vs.grad is None and adv.grad is None  # targets and advantages are constants
    torch.testing.assert_close(values.grad, torch.tensor([[-0.25, 0.0]]))  # c_v·½·2(V − v_s)/B
    # The learner's loss is whatever loss_fn returns (here the reference, counted).
    seen = []

    def spy(*args):
        seen.append(args[5:])
        return impala_loss(*args)

    env = gym.make("CartPole-v1")
    config = IMPALAConfig(envs_per_actor=3, batch_size=6, value_coef=0.25, entropy_coef=0.05)
    learner = IMPALALearner(env.observation_space, env.action_space, config, 10_000, 0, loss_fn=spy)
    learner.update(_collect_unrolls(2)[0], 100)
    assert seen == [(0.25, 0.05)]


def _actor_processes():
    import psutil

    return [p for p in psutil.Process().children(recursive=True) if p.name() == "rlcourse-impala"]


@pytest.mark.parametrize("start_method", ["fork", "spawn"])
def test_impala_learns_cartpole_with_two_local_actors(tmp_path, start_method):
    """Asynchronous, so not bitwise reproducible: a threshold. Observed here: greedy
    evaluation ≈ 380–400 from 20k frames on."""
    import rlcourse

    run = rlcourse.train("impala", "CartPole-v1", 40_000, seed=0, out=tmp_path, progress=False,
                         overrides={"eval_every": 10_000, "start_method": start_method})
    assert run.config["summary"]["start_method"] == start_method
    assert run.eval["eval_return"].max() >= 250, run.eval["eval_return"]
    lag = run.metrics["policy_lag"]
    assert np.all(lag >= 0) and lag.max() <= 20  # actors lag behind the learner, boundedly (a queue of 2 sends)
    frames_per_update = 16 * 8  # unroll_length × batch_size (one actor send of 8 envs × 16 steps)
    assert run.config["summary"]["steps"] == 40_064  # whole sends: 313 × 128
    assert run.config["summary"]["updates"] == 40_064 // frames_per_update
    assert not _actor_processes()  # no orphans


def test_actor_processes_are_visible_by_name(tmp_path):
    """What the two tests around it rely on to find actors (so their checks can fail)."""
    import threading
    import time

    import rlcourse

    seen = []

    def look():
        deadline = time.time() + 60
        while time.time() < deadline and not seen:
            seen.extend(_actor_processes())
            time.sleep(0.2)

    watcher = threading.Thread(target=look, daemon=True)
    watcher.start()
    rlcourse.train("impala", "CartPole-v1", 4_000, seed=2, out=tmp_path, progress=False)
    watcher.join(timeout=5)
    assert seen
    assert not _actor_processes()


def test_a_crashed_actor_is_restarted_and_the_learner_goes_on(tmp_path):
    import os
    import signal
    import threading
    import time

    import rlcourse

    def kill_one():
        deadline = time.time() + 60
        while time.time() < deadline:
            for proc in _actor_processes():
                time.sleep(0.5)
                os.kill(proc.pid, signal.SIGKILL)
                return
            time.sleep(0.2)

    killer = threading.Thread(target=kill_one, daemon=True)
    killer.start()
    run = rlcourse.train("impala", "CartPole-v1", 60_000, seed=1, out=tmp_path, progress=False)
    killer.join(timeout=5)
    assert run.config["summary"]["actor_restarts"] >= 1
    assert run.config["summary"]["steps"] >= 60_000
    assert run.metrics["actor_restarts"].max() >= 1


def test_an_actor_killed_holding_its_queues_lock_blocks_nothing_after_its_restart():
    """A SIGKILL can land while an actor's queue feeder holds the queue's write lock (or a
    slot of its capacity): with one queue per actor, the restarted actor gets a fresh one."""
    import os
    import signal
    import time

    from rlcourse.impala import IMPALAConfig, LocalActors, _networks

    config = IMPALAConfig(num_actors=2, envs_per_actor=1, unroll_length=8, queue_size=2, batch_size=2,
                          start_method="fork")
    pool = LocalActors("CartPole-v1", config, seed_of=lambda i: i)
    pool.publish(_networks(4, 2, config.hidden)[0].state_dict(), 0)
    pool.start()
    try:
        first = pool.queues[0]
        first._wlock.acquire()  # as a writer killed mid-send leaves it (multiprocessing.Queue's own lock)
        os.kill(pool.processes[0].pid, signal.SIGKILL)
        pool.processes[0].join(timeout=10)
        assert pool.dead() == [(0, "exit code -9")]
        pool.restart(0)
        assert pool.queues[0] is not first
        seen, deadline = set(), time.monotonic() + 60
        while seen != {0, 1} and time.monotonic() < deadline:
            item = pool.get(timeout=1.0)
            if item is not None:
                seen.add(item["actor"])
        assert seen == {0, 1}  # both actors deliver, the restarted one included
    finally:
        pool.close()


def test_impala_bad_configuration_is_one_clear_error(tmp_path):
    import rlcourse
    from rlcourse.common.config import ConfigError
    from rlcourse.run import TrainError

    with pytest.raises(ConfigError, match="num_actors must be an integer >= 1"):
        rlcourse.train("impala", "CartPole-v1", 100, out=tmp_path / "a", overrides=["num_actors=0"], progress=False)
    with pytest.raises(ConfigError, match=r"batch_size \(6\) must be a multiple of envs_per_actor \(8\)"):
        rlcourse.train("impala", "CartPole-v1", 100, out=tmp_path / "b", overrides=["batch_size=6"], progress=False)
    with pytest.raises(ConfigError, match="batch_size .* must not exceed queue_size"):
        rlcourse.train("impala", "CartPole-v1", 100, out=tmp_path / "b", overrides=["batch_size=24"], progress=False)
    with pytest.raises(TrainError, match="needs a Discrete action space"):
        rlcourse.train("impala", "Pendulum-v1", 100, out=tmp_path / "c", progress=False)


def test_actors_that_cannot_start_are_one_clear_error(tmp_path):
    """An env that cannot be made in spawned actors (registered in this process only; forked
    actors would inherit it): the learner stops the crash loop with an error instead of
    restarting forever."""
    import gymnasium as gym

    import rlcourse
    from rlcourse.run import TrainError

    gym.register("OnlyHere-v0", entry_point="_envs:cartpole_only_in_the_main_process", max_episode_steps=50)
    with pytest.raises(TrainError, match="actors keep dying"):
        rlcourse.train("impala", "OnlyHere-v0", 5_000, out=tmp_path, progress=False,
                       overrides={"start_method": "spawn"})
    assert not _actor_processes()


def test_auto_start_method_forks_only_where_it_is_safe():
    """'auto' forks (instant start) in a single-threaded process on Linux, tqdm's monitor
    thread aside, and spawns once another thread runs (forking a threaded process, e.g. a
    notebook kernel, can deadlock)."""
    import subprocess
    import sys

    code = ("import threading, tqdm, rlcourse.impala as m\n"
            "print(m.resolve_start_method('auto'))\n"
            "bar = tqdm.tqdm(total=1, disable=True); tqdm.tqdm(total=1).close()  # tqdm's monitor thread\n"
            "from tqdm import TMonitor\n"
            "assert any(isinstance(t, TMonitor) for t in threading.enumerate())\n"
            "print(m.resolve_start_method('auto'))\n"
            "e = threading.Event(); t = threading.Thread(target=e.wait); t.start()\n"
            "print(m.resolve_start_method('auto')); e.set(); t.join()\n"
            "print(m.resolve_start_method('spawn'))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    fork = "fork" if sys.platform.startswith("linux") else "spawn"
    assert out == [fork, fork, "spawn", "spawn"]


def test_ray_backend_learns_the_same_short_job_and_restarts_a_killed_actor(tmp_path):
    """``backend=ray`` against a local Ray started here: the same threshold as the local
    test, one actor killed mid-run and replaced, no Ray actor left afterwards."""
    import os
    import signal
    import threading
    import time

    import psutil

    import rlcourse

    ray = pytest.importorskip("ray")

    def ray_actor_processes():
        return [p for p in psutil.process_iter(["name", "cmdline"])
                if "ActorCore" in (p.info["name"] or "") + " ".join(p.info["cmdline"] or [])]

    killed = []

    def kill_one():
        deadline = time.time() + 90
        while time.time() < deadline and not killed:
            for proc in ray_actor_processes():
                time.sleep(2.0)
                os.kill(proc.pid, signal.SIGKILL)
                killed.append(proc.pid)
                return
            time.sleep(0.2)

    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
    try:
        killer = threading.Thread(target=kill_one, daemon=True)
        killer.start()
        run = rlcourse.train("impala", "CartPole-v1", 60_000, seed=0, out=tmp_path, progress=False,
                             overrides={"eval_every": 15_000, "backend": "ray"})
        killer.join(timeout=5)
        deadline = time.time() + 20
        while ray_actor_processes() and time.time() < deadline:  # ray.kill is asynchronous
            time.sleep(0.5)
        assert not ray_actor_processes()
    finally:
        ray.shutdown()
    assert killed and run.config["summary"]["actor_restarts"] >= 1
    assert run.eval["eval_return"].max() >= 250, run.eval["eval_return"]
    # Bounded lag. The replaced actor gets unrolls only once it is up, so after the restart no
    # unroll is far behind (one built on the weights of before the kill would lag by the
    # updates since). Before it, an actor starved of CPU (two test workers and Ray share two
    # cores) can deliver an unroll some 60 updates old (seen in CI: 61 of 121), so there
    # only the median is bounded.
    lag = run.metrics["policy_lag"]
    replaced = run.metrics["actor_restarts"] >= 1
    assert np.all(lag >= 0) and np.median(lag) <= 10, np.percentile(lag, [50, 90, 100])
    assert replaced.sum() > 20 and lag[replaced].max() < 60, lag[replaced]
    assert run.config["hyperparameters"]["backend"] == "ray"


def test_actors_end_when_their_learner_is_killed_outright(tmp_path):
    """SIGKILL leaves no chance to set ``stop``: the actors must notice the learner is gone."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "learner.py"
    script.write_text(
        "import rlcourse\n"
        "if __name__ == '__main__':\n"
        f"    rlcourse.train('impala', 'CartPole-v1', 10**8, out={str(tmp_path / 'run')!r}, progress=False)\n"
    )
    learner = subprocess.Popen([sys.executable, str(script)])
    try:
        deadline = time.time() + 90
        while time.time() < deadline and len(_actors_of(learner.pid)) < 2:
            time.sleep(0.3)
        actors = _actors_of(learner.pid)
        assert len(actors) == 2
    finally:
        os.kill(learner.pid, signal.SIGKILL)
        learner.wait(timeout=30)
    import psutil

    gone, alive = psutil.wait_procs(actors, timeout=15)
    for proc in alive:  # do not leave them behind even when the test fails
        proc.kill()
    assert not alive, [p.pid for p in alive]


def _actors_of(pid):
    import psutil

    with contextlib.suppress(psutil.NoSuchProcess):
        return [p for p in psutil.Process(pid).children() if p.name() == "rlcourse-impala"]
    return []
