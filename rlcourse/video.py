"""Render a policy to an animated GIF and show it in a notebook.

GIF, written with Pillow (already a matplotlib dependency), rather than mp4: mp4 needs an ffmpeg binary, which
this project does not install. MuJoCo renders offscreen; on a machine without a display set ``MUJOCO_GL=egl``
(or ``osmesa``) before importing mujoco — done here when nothing else chose a backend.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rlcourse.common.evaluation import evaluate_policy


def record_policy(policy: Callable, env, path, seed: int = 0, max_steps: int = 1000, fps: int | None = None,
                  size: int = 320) -> dict:
    """Run one episode of ``policy`` (obs → action) and write it to ``path`` as a GIF; returns
    ``{"path", "frames", "return"}``.

    ``env`` is a gymnasium env id, or an env with a spec (re-made with ``render_mode="rgb_array"``);
    ``seed`` picks the episode (the first evaluation episode of that seed); ``fps`` defaults to
    the env's ``render_fps``; ``size`` is the width and height in pixels of MuJoCo frames.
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
    entry = gym.spec(spec if isinstance(spec, str) else spec.id).entry_point
    if isinstance(entry, str) and "mujoco" in entry:
        kwargs.update(width=size, height=size)
    # RenderCollection keeps the frame of the reset and of every step; the env's own time limit still applies.
    render_env = gym.wrappers.RenderCollection(gym.wrappers.TimeLimit(gym.make(spec, **kwargs), int(max_steps)))
    try:
        total = float(evaluate_policy(render_env, policy, 1, seed)[0])
        frames = render_env.render()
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
