"""IMPALA (Espeholt et al. 2018): V-trace, the off-policy correction of its learner.

Reads top to bottom: the pure functions a lesson asks for (importance weights, V-trace, the
loss), the config, the actors (:class:`ActorCore`, hosted by :class:`LocalActors` processes or
:class:`RayActors`), the learner and its loop, then ``train()``.

Actors run a behaviour policy μ (a lagging copy of the learner's policy π) and send
unrolls x_s, a_s, r_s of length n. With truncated importance weights

    ρ_t = min(ρ̄, π(a_t|x_t)/μ(a_t|x_t)),   c_i = λ·min(c̄, π(a_i|x_i)/μ(a_i|x_i)),

the n-step V-trace target (Espeholt et al. 2018, eq. 1) is

    v_s = V(x_s) + Σ_{t=s}^{s+n−1} γ^{t−s} (Π_{i=s}^{t−1} c_i) δ_t V,
    δ_t V = ρ_t (r_t + γ V(x_{t+1}) − V(x_t)),

computed backwards by v_s − V(x_s) = δ_s V + γ c_s (v_{s+1} − V(x_{s+1})) (Remark 1). Here
γ is per step (``discounts[t]`` = γ·(1 − terminated_t)), so a zero cuts the trace at an
episode end and a time-limit truncation keeps bootstrapping. The policy gradient uses the
advantage ρ^pg_s (r_s + γ_s v_{s+1} − V(x_s)) with its own truncation ρ̄_pg and the V-trace
target v_{s+1} of the next state, not V(x_{s+1}) (section 4.2).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import multiprocessing
import queue as queue_module
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
import torch.multiprocessing as mp
from torch import nn
from tqdm import TMonitor

from rlcourse.common.config import (
    Config,
    ConfigError,
    hp,
    layer_widths,
    non_negative,
    one_of,
    positive,
    positive_int,
    unit_interval,
)
from rlcourse.common.networks import mlp
from rlcourse.common.runs import RunDir
from rlcourse.common.session import Session
from rlcourse.pg import _CategoricalAgent, _check_rate, _step
from rlcourse.registry import TrainError

__all__ = ["ActorCore", "IMPALAConfig", "IMPALALearner", "LocalActors", "RayActors", "importance_weights",
           "train", "vtrace"]


def importance_weights(behaviour_log_probs, target_log_probs, clip: float | None = 1.0) -> torch.Tensor:
    """min(clip, π/μ) from log-probabilities, computed as exp(log π − log μ); ``clip=None``
    leaves the ratio untruncated. Detached."""
    with torch.no_grad():
        ratio = torch.exp(torch.as_tensor(target_log_probs, dtype=torch.float32)
                          - torch.as_tensor(behaviour_log_probs, dtype=torch.float32))
        return ratio if clip is None else torch.clamp(ratio, max=clip)


def vtrace(behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value,
           clip_rho: float = 1.0, clip_pg_rho: float = 1.0, lam: float = 1.0, clip_c: float = 1.0):
    """V-trace targets and policy-gradient advantages (Espeholt et al. 2018, eq. 1, Remarks 1–2):
    ``(vs, pg_advantages)``, both [T, B], without gradient. Time-major [T, B] inputs:
    ``behaviour_log_probs`` log μ(a_t|x_t), ``target_log_probs`` log π(a_t|x_t), ``rewards``,
    ``discounts`` γ·(1 − terminated_t) (a 0 cuts the trace after step t) and the critic's ``values``
    V(x_t); ``bootstrap_value`` [B] is V(x_T), the state after the last step. ``clip_rho`` is ρ̄,
    ``clip_pg_rho`` ρ̄_pg, ``clip_c`` c̄ and ``lam`` λ ∈ [0, 1]."""
    with torch.no_grad():
        log_mu, log_pi, rewards, discounts, values, bootstrap_value = (
            torch.as_tensor(x, dtype=torch.float32)
            for x in (behaviour_log_probs, target_log_probs, rewards, discounts, values, bootstrap_value))
        shapes = {t.shape for t in (log_mu, log_pi, rewards, discounts, values)}
        if len(shapes) != 1 or values.ndim != 2 or bootstrap_value.shape != values.shape[1:]:
            raise ValueError("vtrace expects time-major [T, B] log-probs, rewards, discounts and values and a [B] "
                             f"bootstrap_value; got {[tuple(s) for s in shapes]} and {tuple(bootstrap_value.shape)}")
        _check_rate("lam", lam)
        if min(clip_rho, clip_pg_rho, clip_c) <= 0:
            raise ValueError("clip_rho, clip_pg_rho and clip_c must be > 0")
        ratio = torch.exp(log_pi - log_mu)
        rho = torch.clamp(ratio, max=clip_rho)
        cs = lam * torch.clamp(ratio, max=clip_c)
        next_values = torch.cat([values[1:], bootstrap_value[None]], 0)
        deltas = rho * (rewards + discounts * next_values - values)
        corrections = torch.empty_like(values)  # v_s − V(x_s)
        acc = torch.zeros_like(bootstrap_value)
        for t in range(values.shape[0] - 1, -1, -1):
            acc = deltas[t] + discounts[t] * cs[t] * acc
            corrections[t] = acc
        vs = values + corrections
        next_vs = torch.cat([vs[1:], bootstrap_value[None]], 0)
        pg_advantages = torch.clamp(ratio, max=clip_pg_rho) * (rewards + discounts * next_vs - values)
        return vs, pg_advantages


def impala_loss(target_log_probs, entropy, values, vs, pg_advantages, value_coef: float = 0.5,
                entropy_coef: float = 0.01) -> torch.Tensor:
    """IMPALA's loss over a [T, B] batch (Espeholt et al. 2018, §4.2): the policy gradient
    with V-trace advantages A_s, value regression on the V-trace targets v_s, an entropy bonus,

        L = −mean log π(a_s|x_s)·A_s + c_v·½·mean (v_s − V(x_s))² − c_e·mean H[π(·|x_s)],

    with v_s and A_s constants (no gradient reaches them)."""
    policy_loss = -(target_log_probs * pg_advantages.detach()).mean()
    value_loss = 0.5 * ((vs.detach() - values) ** 2).mean()
    return policy_loss + value_coef * value_loss - entropy_coef * entropy.mean()


@dataclass
class IMPALAConfig(Config):
    """IMPALA hyperparameters (Espeholt et al. 2018, scaled down to CartPole on a laptop): the
    defaults learn CartPole fast but can fall back after reaching 475; :data:`STABLE` holds."""

    num_actors: int = hp(2, "Actor processes, each with its own envs and policy copy.", positive_int)
    envs_per_actor: int = hp(8, "Envs each actor steps in lock-step (one batched forward pass per step); "
                             "an actor sends their unrolls together.", positive_int)
    unroll_length: int = hp(16, "Env steps per unroll (the trace length n).", positive_int)
    batch_size: int = hp(8, "Unrolls per update, taken in arrival order (a multiple of envs_per_actor).",
                         positive_int)
    queue_size: int = hp(2, "Sends (envs_per_actor unrolls each) buffered between actors and learner, split evenly "
                         "between the actors' queues; an actor waits when its queue is full.", positive_int)
    optimizer: str = hp("rmsprop", "'rmsprop' (α = 0.99, no momentum, as Espeholt et al. 2018) or 'adam'.",
                        one_of("adam", "rmsprop"))
    optimizer_eps: float = hp(0.01, "ε of the optimizer's √v + ε. The paper's large 0.01 damps the steps after a "
                              "stretch of tiny gradients (episodes at the time limit), where Adam's 1e-8 blew up.",
                              positive)
    learning_rate: float = hp(2e-3, "Step size (initial, with lr_decay).", positive)
    lr_decay: bool = hp(True, "Decay the learning rate linearly to 0 over the run.")
    gamma: float = hp(0.99, "Discount factor γ.", unit_interval)
    entropy_coef: float = hp(0.01, "Weight of the entropy bonus.", non_negative)
    value_coef: float = hp(0.5, "Weight of the value (baseline) loss.", non_negative)
    max_grad_norm: float = hp(1.0, "Clip the gradient norm to this (0 = off).", non_negative)
    clip_rho: float = hp(1.0, "ρ̄: truncation of the importance weights in the V-trace target.", positive)
    clip_pg_rho: float = hp(1.0, "ρ̄_pg: truncation in the policy-gradient advantage.", positive)
    clip_c: float = hp(1.0, "c̄: truncation of the trace coefficients c_i = λ·min(c̄, π/μ).", positive)
    vtrace_lambda: float = hp(1.0, "λ of the traces c_i = λ·min(c̄, π/μ).", unit_interval)
    normalize_advantages: bool = hp(False, "Standardise the advantages of each batch (part of STABLE: a failure's "
                                           "large advantages then move the policy no more than any other batch's).")
    off_policy_correction: bool = hp(True, "Correct for the lag with V-trace's importance weights; False "
                                     "treats every unroll as on-policy (π/μ taken as 1: n-step returns).")
    max_policy_lag: int = hp(0, "Drop unrolls of policies over this many updates old (0 = keep all).", non_negative)
    backend: str = hp("local", "Where actors run: 'local' (processes on this machine) or 'ray' (Ray actors).")
    start_method: str = hp("auto", "backend=local: how actors start. 'fork' is instant, 'spawn' imports torch first "
                           "(about 2 s); 'auto' forks on Linux if this process runs no other thread (forking a "
                           "threaded one, e.g. a notebook kernel, can deadlock), else spawns.",
                           one_of("auto", "fork", "spawn", "forkserver"))
    ray_address: str = hp("", "backend=ray: '' uses the running Ray or starts a local one; 'auto' joins the "
                          "cluster of this machine; or a cluster address.")
    hidden: tuple = hp((64, 64), "Hidden layer widths of the policy and value networks.", layer_widths)
    eval_every: int = hp(20_000, "Env frames between evaluations of the greedy policy.", positive_int)
    eval_episodes: int = hp(5, "Episodes per evaluation.", positive_int)
    checkpoint_every: int = hp(50_000, "Env frames between learner checkpoints.", positive_int)

    def validate(self) -> None:
        if self.backend not in ("local", "ray"):
            raise ConfigError(f"backend must be 'local' or 'ray', got {self.backend!r}")
        if self.batch_size % self.envs_per_actor:
            raise ConfigError(f"batch_size ({self.batch_size}) must be a multiple of envs_per_actor "
                              f"({self.envs_per_actor}): an actor sends the unrolls of all its envs together")
        if self.batch_size > self.queue_size * self.envs_per_actor:
            raise ConfigError(f"batch_size ({self.batch_size}) must not exceed queue_size × envs_per_actor "
                              f"({self.queue_size} × {self.envs_per_actor}): a batch is taken from the unrolls "
                              "waiting in the queue")
        super().validate()


# Against the collapse (docs/benchmarks.md, "IMPALA: the reward collapse"): the defaults plus
# advantage normalisation. Not the default: it learns more slowly (same table), and lesson 09 and
# short runs want the fast learner. Use: IMPALAConfig(**STABLE), or --set normalize_advantages=true.
STABLE = {"normalize_advantages": True}


# --- the actor process ---------------------------------------------------------------------


def _networks(obs_dim: int, n_actions: int, hidden) -> tuple[nn.Module, nn.Module]:
    hidden = [int(h) for h in hidden]
    return (mlp(obs_dim, n_actions, hidden, activation=nn.Tanh), mlp(obs_dim, 1, hidden, activation=nn.Tanh))


def _prctl(option: int, arg) -> None:
    """Linux's prctl(2) for this process (15: PR_SET_NAME, 1: PR_SET_PDEATHSIG); elsewhere nothing."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).prctl(option, arg, 0, 0, 0)


class ActorCore:
    """An actor, whichever backend hosts it: steps ``num_envs`` envs in lock-step with its own policy
    copy (one batched forward pass per step makes an actor cheap) and returns their unrolls,
    time-major [T, E], with the behaviour log-probabilities μ(a|x) and the policy version."""

    def __init__(self, actor_id: int, env_spec, hidden, unroll_length: int, num_envs: int, seed: int) -> None:
        torch.set_num_threads(1)
        # Same-step autoreset: the observation after an episode end is already the reset
        # one, and the real last state arrives in info["final_obs"] (kept for truncations).
        self.envs = gym.vector.SyncVectorEnv([functools.partial(gym.make, env_spec) for _ in range(num_envs)],
                                             autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        self.n_actions = int(self.envs.single_action_space.n)
        self.obs_dim = int(self.envs.single_observation_space.shape[0])
        self.policy, _ = _networks(self.obs_dim, self.n_actions, hidden)
        self.policy.requires_grad_(False)
        self.actor_id, self.T, self.E = actor_id, unroll_length, num_envs
        self.rng = np.random.default_rng(seed)
        self.version = -1
        self.obs, _ = self.envs.reset(seed=seed)
        self.ep_return, self.ep_length = np.zeros(num_envs), np.zeros(num_envs, np.int64)

    def set_weights(self, state: dict, version: int) -> None:
        self.policy.load_state_dict(state)
        self.version = int(version)

    def unroll(self) -> dict:
        T, E, obs_dim = self.T, self.E, self.obs_dim
        u = {"obs": np.zeros((T + 1, E, obs_dim), np.float32), "actions": np.zeros((T, E), np.int64),
             "rewards": np.zeros((T, E), np.float32), "terminated": np.zeros((T, E), bool),
             "truncated": np.zeros((T, E), bool), "final_obs": np.zeros((T, E, obs_dim), np.float32),
             "log_probs": np.zeros((T, E), np.float32)}
        episodes = []
        obs = self.obs
        for t in range(T):
            with torch.no_grad():
                logits = self.policy(torch.as_tensor(obs, dtype=torch.float32)).numpy().astype(np.float64)
            logp = logits - logits.max(axis=1, keepdims=True)
            logp -= np.log(np.exp(logp).sum(axis=1, keepdims=True))
            # Inverse-CDF sampling, one uniform per env.
            below = np.exp(logp).cumsum(axis=1) < self.rng.random((E, 1))
            actions = np.minimum(below.sum(axis=1), self.n_actions - 1)
            next_obs, reward, terminated, truncated, info = self.envs.step(actions)
            u["obs"][t], u["actions"][t], u["rewards"][t] = obs, actions, reward
            u["terminated"][t], u["truncated"][t] = terminated, truncated
            u["log_probs"][t] = logp[np.arange(E), actions]
            self.ep_return += reward
            self.ep_length += 1
            for i in np.flatnonzero(terminated | truncated):
                if truncated[i] and not terminated[i]:
                    u["final_obs"][t, i] = info["final_obs"][i]  # the real last state, to bootstrap from
                episodes.append((float(self.ep_return[i]), int(self.ep_length[i])))
                self.ep_return[i], self.ep_length[i] = 0.0, 0
            obs = next_obs
        u["obs"][T] = self.obs = obs
        return {**u, "version": self.version, "actor": self.actor_id, "episodes": episodes}

    def close(self) -> None:
        self.envs.close()


def _actor_main(actor_id: int, env_spec, hidden, unroll_length: int, num_envs: int, seed: int, shared: dict,
                version, unrolls, stop) -> None:
    """A local actor process: an :class:`ActorCore` that reloads the shared weights whenever
    the learner published a new version and puts its unrolls on its own queue."""
    _prctl(15, b"rlcourse-impala")  # PR_SET_NAME (15 bytes at most): ps/top tell actors apart by it
    # End with the learner even if it was killed outright (SIGKILL, OOM) and never set ``stop``:
    # Linux sends SIGTERM on the parent's death (PR_SET_PDEATHSIG); everywhere, running() looks.
    _prctl(1, int(signal.SIGTERM))
    parent = multiprocessing.parent_process()  # None when run inside the learner's process
    # A forked actor inherits the learner's SIGINT handler (which defers Ctrl-C); the default
    # one makes Ctrl-C end the actor's loop below, as in a spawned actor.
    signal.signal(signal.SIGINT, signal.default_int_handler)

    def running() -> bool:
        return not stop.is_set() and (parent is None or parent.is_alive())

    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C reaches the whole group: the learner stops us
        core = ActorCore(actor_id, env_spec, hidden, unroll_length, num_envs, seed)
        while running():
            published = version.value  # −1 while the learner writes the weights
            if published >= 0 and published != core.version:
                core.set_weights(shared, published)
            item = core.unroll()
            while running():
                with contextlib.suppress(queue_module.Full):
                    unrolls.put(item, timeout=0.5)
                    break
        core.close()


# --- the learner ---------------------------------------------------------------------------


class IMPALALearner(_CategoricalAgent):
    """The learner's policy and value networks, its optimiser, and the V-trace update."""

    NAME = "impala"
    METRIC_COLUMNS = [*_CategoricalAgent.METRIC_COLUMNS, "policy_lag", "frames_per_s", "actor_restarts"]

    def __init__(self, obs_space, action_space, config: IMPALAConfig, total_steps: int, seed: int,
                 vtrace_fn=None, loss_fn=None) -> None:
        super().__init__(obs_space, action_space, config, seed, value=True)
        self.vtrace_fn = vtrace_fn or vtrace  # a student's vtrace and impala_loss plug in here
        self.loss_fn = loss_fn or impala_loss
        self.params = [*self.policy.parameters(), *self.value.parameters()]
        self.optimizer = self._optimizer(rmsprop_eps=config.optimizer_eps, adam_eps=config.optimizer_eps)
        self.total_steps = int(total_steps)

    def update(self, batch: list[dict], frames: int) -> None:
        """One V-trace update from ``batch``: actor sends of [T, E] unrolls, joined to [T, B]."""
        c = self.config
        if c.lr_decay:
            for group in self.optimizer.param_groups:
                group["lr"] = c.learning_rate * max(0.0, 1.0 - frames / self.total_steps)
        stack = {k: torch.as_tensor(np.concatenate([u[k] for u in batch], axis=1)) for k in
                 ("obs", "actions", "rewards", "terminated", "truncated", "final_obs", "log_probs")}
        dist = self._distribution(stack["obs"][:-1])  # obs are [T+1, B, obs_dim]
        target_log_probs = dist.log_prob(stack["actions"])
        values = self.value(stack["obs"]).squeeze(-1)  # [T+1, B]
        with torch.no_grad():
            # A truncation cuts the trace (the next state in the unroll is a reset) but is not
            # terminal: its bootstrap value γ·V(real last state) moves into the reward.
            truncated = (stack["truncated"] & ~stack["terminated"]).float()
            rewards = stack["rewards"].float() + c.gamma * truncated * self.value(stack["final_obs"]).squeeze(-1)
        discounts = c.gamma * (1.0 - (stack["terminated"] | stack["truncated"]).float())
        pi_log_probs = target_log_probs.detach()
        # Without the correction μ is taken to be π: every weight is 1 and V-trace reduces to
        # the on-policy n-step return (Espeholt et al. 2018, Remark 2; their "no correction").
        mu_log_probs = stack["log_probs"] if c.off_policy_correction else pi_log_probs
        vs, pg_adv = self.vtrace_fn(mu_log_probs, pi_log_probs, rewards, discounts, values[:-1].detach(),
                                    values[-1].detach(), c.clip_rho, c.clip_pg_rho, c.vtrace_lambda, c.clip_c)
        vs, pg_adv = torch.as_tensor(vs).detach(), torch.as_tensor(pg_adv).detach()
        if c.normalize_advantages:
            pg_adv = (pg_adv - pg_adv.mean()) / (pg_adv.std() + 1e-8)
        entropy = dist.entropy()
        loss = self.loss_fn(target_log_probs, entropy, values[:-1], vs, pg_adv, c.value_coef, c.entropy_coef)
        grad_norm = _step(self.optimizer, loss, self.params, c.max_grad_norm or 1e12)  # 0 = off (a bound of 1e12)
        self.updates += 1
        with torch.no_grad():  # the loss's parts, for metrics.csv
            self.last = {"policy_loss": float(-(target_log_probs * pg_adv).mean()),
                         "value_loss": float(0.5 * ((vs - values[:-1]) ** 2).mean()),
                         "entropy": float(entropy.mean()), "grad_norm": grad_norm}


def resolve_start_method(requested: str) -> str:
    """The multiprocessing start method for ``start_method`` (see :class:`IMPALAConfig`)."""
    if requested != "auto":
        return requested
    # tqdm's monitor thread (started by any progress bar, even a disabled one) does not count:
    # it sleeps between checks of tqdm's own bars, which an actor never touches.
    others = [t for t in threading.enumerate() if t is not threading.current_thread() and not isinstance(t, TMonitor)]
    if "fork" in multiprocessing.get_all_start_methods() and sys.platform.startswith("linux") and not others:
        return "fork"
    return "spawn"


class LocalActors:
    """Actors as local processes (the default backend). The weights are in shared memory with a
    version number, and each actor has its own bounded queue for its unrolls: no lock is shared
    between processes, so an actor that dies at any moment (SIGKILL included) cannot leave the
    learner or another actor waiting on a lock it held. The learner writes the version −1 while
    it copies new weights in; an actor that saw the version change during its copy reloads."""

    POLL_SECONDS = 0.001  # the learner's pause between looks at empty queues

    def __init__(self, spec, config: IMPALAConfig, seed_of) -> None:
        self.start_method = resolve_start_method(config.start_method)
        self.ctx, self.spec, self.config, self.seed_of = mp.get_context(self.start_method), spec, config, seed_of
        self.shared: dict | None = None
        self.version, self.stop = self.ctx.Value("l", 0, lock=False), self.ctx.Event()
        self.per_actor = -(-config.queue_size // config.num_actors)  # ceil: at least queue_size sends in all
        self.queues: list = []  # one bounded queue per actor
        self.processes: list = []
        self.next_queue = 0

    def publish(self, state: dict, version: int) -> None:
        if self.shared is None:
            self.shared = {k: v.clone().share_memory_() for k, v in state.items()}
        self.version.value = -1
        for k, v in state.items():
            self.shared[k].copy_(v)
        self.version.value = version

    def _spawn(self, actor_id: int):
        c = self.config
        p = self.ctx.Process(target=_actor_main, name=f"rlcourse-impala-actor-{actor_id}", daemon=True,
                             args=(actor_id, self.spec, c.hidden, c.unroll_length, c.envs_per_actor,
                                   self.seed_of(actor_id), self.shared, self.version, self.queues[actor_id], self.stop))
        p.start()
        return p

    def start(self) -> None:
        self.queues = [self.ctx.Queue(maxsize=self.per_actor) for _ in range(self.config.num_actors)]
        self.processes = [self._spawn(i) for i in range(self.config.num_actors)]

    def get(self, timeout: float) -> dict | None:
        """The next unroll from any actor, taking the queues in turn, or None after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            for _ in range(len(self.queues)):
                q = self.queues[self.next_queue]
                self.next_queue = (self.next_queue + 1) % len(self.queues)
                with contextlib.suppress(queue_module.Empty):
                    return q.get_nowait()
            if time.monotonic() >= deadline:
                return None
            time.sleep(self.POLL_SECONDS)

    def dead(self) -> list[tuple[int, str]]:
        return [(i, f"exit code {p.exitcode}") for i, p in enumerate(self.processes) if not p.is_alive()]

    def restart(self, actor_id: int) -> None:
        self.queues[actor_id] = self.ctx.Queue(maxsize=self.per_actor)  # the dead one's may be left half-written
        self.processes[actor_id] = self._spawn(actor_id)

    def close(self) -> None:
        self.stop.set()
        for p in self.processes:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
        for q in self.queues:
            with contextlib.suppress(Exception):
                while True:
                    q.get_nowait()
            q.close()


class RayActors:
    """Actors as Ray actors (``backend="ray"``), as :class:`LocalActors`: each has up to
    ``IN_FLIGHT`` unroll calls queued, so it never idles waiting for the learner, which takes
    whichever finishes first (``ray.wait``); new weights go out with an actor's next call (one
    ``ray.put`` per version), so publishing never blocks. Uses the running Ray, else
    ``ray.init(address=config.ray_address or None)`` (a cluster's nodes need rlcourse installed)."""

    IN_FLIGHT = 2  # one unroll running, one queued behind it: the queue of the local backend

    def __init__(self, spec, config: IMPALAConfig, seed_of) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("backend=ray needs Ray, which is not installed: pip install -e '.[ray]'") from None
        self.ray, self.spec, self.config, self.seed_of = ray, spec, config, seed_of
        if not ray.is_initialized():
            ray.init(address=config.ray_address or None, include_dashboard=False, log_to_driver=False,
                     ignore_reinit_error=True)
        self.remote_core = ray.remote(num_cpus=1, max_restarts=0)(ActorCore)
        self.actors: list = [None] * config.num_actors
        self.sent_version = [-1] * config.num_actors
        self.in_flight: dict = {}  # object ref → actor id
        self.starting: dict = {}  # ref of a new actor's first set_weights → actor id
        self.failed: dict[int, str] = {}
        self.weights, self.version = None, -1

    def publish(self, state: dict, version: int) -> None:
        self.weights, self.version = self.ray.put({k: v.clone() for k, v in state.items()}), int(version)

    def _submit(self, actor_id: int) -> None:
        actor = self.actors[actor_id]
        if self.sent_version[actor_id] != self.version:
            actor.set_weights.remote(self.weights, self.version)  # runs before the unroll: calls keep order
            self.sent_version[actor_id] = self.version
        self.in_flight[actor.unroll.remote()] = actor_id

    def _launch(self, actor_id: int) -> None:
        # Unrolls are queued only once the actor is up: queued behind a start-up of seconds,
        # they would carry weights hundreds of updates old.
        c = self.config
        self.actors[actor_id] = self.remote_core.remote(actor_id, self.spec, c.hidden, c.unroll_length,
                                                        c.envs_per_actor, self.seed_of(actor_id))
        self.sent_version[actor_id] = self.version
        self.starting[self.actors[actor_id].set_weights.remote(self.weights, self.version)] = actor_id

    def start(self) -> None:
        for i in range(len(self.actors)):
            self._launch(i)

    def get(self, timeout: float) -> dict | None:
        ready, _ = self.ray.wait([*self.in_flight, *self.starting], num_returns=1, timeout=timeout)
        if not ready:
            return None
        first = ready[0] in self.starting  # a new actor's first set_weights: it is up, or failed to start
        actor_id = (self.starting if first else self.in_flight).pop(ready[0])
        try:
            item = self.ray.get(ready[0])
        except self.ray.exceptions.RayError as exc:
            self.failed[actor_id] = type(exc).__name__
            self.in_flight = {ref: i for ref, i in self.in_flight.items() if i != actor_id}  # its other calls fail too
            return None
        for _ in range(self.IN_FLIGHT if first else 1):
            self._submit(actor_id)
        return None if first else item

    def dead(self) -> list[tuple[int, str]]:
        return list(self.failed.items())

    def restart(self, actor_id: int) -> None:
        with contextlib.suppress(Exception):
            self.ray.kill(self.actors[actor_id])
        self.failed.pop(actor_id, None)
        self._launch(actor_id)

    def close(self) -> None:
        for actor in self.actors:
            with contextlib.suppress(Exception):
                self.ray.kill(actor)
        self.in_flight.clear()
        self.starting.clear()


MAX_FAILED_STARTS = 3  # per actor, without a single unroll in between


def run_impala(learner: IMPALALearner, env, eval_env, run: RunDir, total_steps: int, seed: int, eval_every: int,
               eval_episodes: int, checkpoint_every: int, progress: bool = True, desc: str = "impala") -> dict:
    """The learner loop: consume unrolls as they arrive (no waiting for a slow actor), update,
    publish weights, log; restart crashed actors; stop every actor on the way out (end, Ctrl-C or
    error). ``total_steps`` counts env frames of all actors. A resume restores the learner (networks,
    optimiser, frame count); actors restart from fresh envs with the restored weights."""
    c = learner.config
    with Session(learner, run, eval_env, total_steps, seed, eval_every, eval_episodes, checkpoint_every, progress,
                 desc, unit="frame", refresh_every=1) as session:
        restarts = (session.resumed or {}).get("restarts", 0)

        def seed_of(actor_id: int) -> int:
            return seed * 1000 + actor_id + 100 * restarts + 7919 * learner.updates

        if env.spec is None:
            raise ValueError("impala needs an env id or an env made by gymnasium.make (actors re-make it by its spec)")
        pool = (RayActors if c.backend == "ray" else LocalActors)(env.spec, c, seed_of)
        pool.publish(learner.policy.state_dict(), learner.updates)
        failed_starts = 0  # restarts since the last unroll arrived: a crash loop is an error
        lags: deque[int] = deque(maxlen=100)

        def loop_state() -> dict:
            return {"restarts": restarts}

        try:
            pool.start()
            started, frames_at_start = time.perf_counter(), session.step
            batch: list[dict] = []
            while session.step < total_steps:
                item = pool.get(timeout=1.0)
                for i, why in pool.dead():  # faults: a dead actor is replaced, the learner goes on
                    restarts += 1
                    failed_starts += 1
                    if failed_starts > MAX_FAILED_STARTS * c.num_actors:
                        raise TrainError(f"impala: actors keep dying before sending anything ({failed_starts} "
                                         f"restarts, last: {why}). From a script, the code that trains must sit "
                                         "under `if __name__ == '__main__':` (spawned actors import it)")
                    print(f"impala: actor {i} died ({why}); restarted", flush=True)
                    pool.restart(i)
                before = session.step
                if item is not None:
                    failed_starts = 0
                    session.step += c.unroll_length * c.envs_per_actor
                    lag = learner.updates - item["version"]
                    fps = (session.step - frames_at_start) / max(time.perf_counter() - started, 1e-9)
                    for ep_return, ep_length in item["episodes"]:
                        session.log_episode(ep_return, ep_length, **learner.metrics(), policy_lag=lag,
                                            frames_per_s=fps, actor_restarts=restarts)
                    if not (c.max_policy_lag and lag > c.max_policy_lag):  # too stale: frames spent, data unused
                        lags.append(lag)
                        batch.append(item)
                    if len(batch) * c.envs_per_actor == c.batch_size:
                        learner.update(batch, session.step)
                        batch = []
                        pool.publish(learner.policy.state_dict(), learner.updates)
                if session.tick(before, loop_state, lag=f"{np.mean(lags or [0]):.1f}"):
                    break
        finally:
            pool.close()
    return session.finish(updates=learner.updates, actor_restarts=restarts,
                          mean_policy_lag=float(np.mean(lags)) if lags else None,
                          start_method=getattr(pool, "start_method", None))


def train(env, steps: int, seed: int = 0, out=None, config: IMPALAConfig | None = None, resume: bool = False,
          progress: bool = True, vtrace_fn=None, loss_fn=None, video: bool = False, tensorboard: bool = False):
    """Train IMPALA for ``steps`` env frames (all actors together) and return the
    :class:`rlcourse.run.Run`; asynchronous, so one seed does not give identical metrics.
    ``vtrace_fn`` and ``loss_fn`` plug in custom (e.g. a student's) :func:`vtrace` and
    :func:`impala_loss`, with the same signatures; they run in the learner, in this process."""
    from rlcourse.run import train_agent

    return train_agent("impala", env, steps, seed, out, config or IMPALAConfig(), resume, progress,
                       agent_kwargs={"vtrace_fn": vtrace_fn, "loss_fn": loss_fn}, video=video, tensorboard=tensorboard)
