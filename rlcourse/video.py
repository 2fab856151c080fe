"""Render a policy to an animated GIF and show it in a notebook.

GIF, written with Pillow (already a matplotlib dependency), rather than mp4: mp4 needs an
ffmpeg binary, which this project does not install. MuJoCo renders offscreen; on a machine
without a display set ``MUJOCO_GL=egl`` (or ``osmesa``) before importing mujoco — done here
when nothing else chose a backend.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rlcourse.common.evaluation import EVAL_SEED_OFFSET


def _frames(policy: Callable, env, seed: int, max_steps: int) -> tuple[list[np.ndarray], float]:
    obs, _ = env.reset(seed=EVAL_SEED_OFFSET + seed * 1000)
    frames, total = [env.render()], 0.0
    for _ in range(max_steps):
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        total += float(reward)
        frames.append(env.render())
        if terminated or truncated:
            break
    return frames, total


def record_policy(policy: Callable, env, path, seed: int = 0, max_steps: int = 1000, fps: int | None = None,
                  size: int = 320) -> dict:
    """Run one episode of ``policy`` (obs → action) and write it to ``path`` as a GIF.

    Args:
        env: a gymnasium env id, or an env with a spec (re-made with ``render_mode="rgb_array"``).
        seed: the episode's seed (the first evaluation episode of that seed).
        fps: frames per second (default: the env's ``render_fps``).
        size: width and height in pixels for MuJoCo envs.
    Returns:
        ``{"path", "frames", "return"}``.
    """
    import gymnasium as gym
    from PIL import Image

    os.environ.setdefault("MUJOCO_GL", "egl")
    if not os.environ.get("XDG_RUNTIME_DIR"):  # else SDL (pygame rendering) warns on stderr
        os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="rlcourse-xdg-")
    spec = env if isinstance(env, str) else env.spec
    if spec is None:
        raise ValueError("record_policy needs an env id or an env made with gymnasium.make (it has a spec)")
    kwargs = {"render_mode": "rgb_array"}
    spec_id = spec if isinstance(spec, str) else spec.id
    entry = gym.spec(spec_id).entry_point
    if isinstance(entry, str) and "mujoco" in entry:
        kwargs.update(width=size, height=size)
    render_env = gym.make(spec, **kwargs)
    try:
        frames, total = _frames(policy, render_env, seed, max_steps)
        fps = fps or render_env.metadata.get("render_fps") or 30
    finally:
        render_env.close()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=max(1, round(1000 / fps)), loop=0,
                   optimize=False)
    return {"path": path, "frames": len(frames), "return": total}


def show(path, width: int = 320):
    """Display a GIF inline in a notebook."""
    from IPython.display import Image as IPImage

    return IPImage(filename=str(path), width=width)
