"""Headless mp4 videos of test episodes with the current base task drawn into every frame."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

CAPTION_HEIGHT = 32


def _pick_tasks(tasks: list[Any], n: int) -> list[Any]:
    """``n`` tasks spread over the base tasks (round robin), so a few videos show every base task."""
    by_base: dict[int, list[Any]] = {}
    for task in tasks:
        by_base.setdefault(int(task.base_task_id), []).append(task)
    picked: list[Any] = []
    queues = [list(v) for _, v in sorted(by_base.items())]
    while len(picked) < n and any(queues):
        for queue in queues:
            if queue and len(picked) < n:
                picked.append(queue.pop(0))
    return picked


def caption_frame(frame: np.ndarray, text: str, min_width: int = 256) -> np.ndarray:
    """
    Upscale a small frame (nearest neighbour) to at least ``min_width`` and draw ``text`` in a band above it.

    :param frame: (H, W, 3) uint8
    :param text: the caption
    :param min_width: frames narrower than this are upscaled by an integer factor
    :return: (H' + CAPTION_HEIGHT, W', 3) uint8 with H', W' multiples of 16 (what H.264 encoders want)
    """
    from PIL import Image, ImageDraw

    frame = np.asarray(frame, dtype=np.uint8)
    scale = max(1, int(np.ceil(min_width / frame.shape[1])))
    if scale > 1:
        frame = frame.repeat(scale, axis=0).repeat(scale, axis=1)
    height, width = frame.shape[:2]
    pad_h, pad_w = (-(height + CAPTION_HEIGHT)) % 16, (-width) % 16
    canvas = np.zeros((height + CAPTION_HEIGHT + pad_h, width + pad_w, 3), dtype=np.uint8)
    canvas[CAPTION_HEIGHT : CAPTION_HEIGHT + height, :width] = frame
    image = Image.fromarray(canvas)
    ImageDraw.Draw(image).text((6, 8), text, fill=(255, 255, 255))
    return np.asarray(image)


def record_videos(
    model: Any,
    make_env: Callable[[], gym.Env],
    tasks: list[Any],
    n_videos: int,
    folder: str,
    fps: int = 20,
    seed: int = 0,
) -> list[str]:
    """
    Render ``n_videos`` deterministic test episodes to ``<folder>/<i>_<base task>.mp4``.

    The caption shows the base task and target of the *current* task (it changes at a switch on a
    non-stationary env), the step and the return so far.

    :param model: anything with ``predict``
    :param make_env: builds one test env with ``render_mode="rgb_array"``, wrapped as the model needs
    :param tasks: the test tasks to choose from
    :param n_videos: number of episodes
    :param folder: output folder
    :param fps: frames per second
    :param seed: reset seed of the first episode (+ i for the others)
    :return: the mp4 paths
    """
    import imageio

    os.makedirs(folder, exist_ok=True)
    env = make_env()
    paths = []
    for i, task in enumerate(_pick_tasks(tasks, n_videos)):
        obs, info = env.reset(seed=seed + i, options={"task": task})
        frames, total, step, done = [], 0.0, 0, False
        while True:
            current = info.get("task", task)
            target = ", ".join(f"{t:.2f}" for t in current.target)
            text = f"{current.base_task} [{target}] | step {step} | return {total:.1f}"
            frames.append(caption_frame(env.render(), text))
            if done:
                break
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(reward)
            step += 1
            done = bool(terminated or truncated)
        path = os.path.join(folder, f"{i}_{task.base_task}.mp4")
        imageio.mimsave(path, frames, fps=fps, macro_block_size=16)
        paths.append(path)
    env.close()
    return paths
