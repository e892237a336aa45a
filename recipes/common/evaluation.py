"""Episode outcomes, evaluation episodes and their videos."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from recipes.common.seeding import rng_state, set_rng_state

VIDEO_FPS = 10


def first_episode(batch):
    """The transitions of the episode a collector batch starts with, up to its first done.

    A collector batch holds one episode's worth of steps. When the episode ends early (the
    object fell off the slope's low edge) the collector resets and the batch runs on into a
    new episode: those steps are stored as transitions, but they are not this episode's.
    """
    batch = batch.reshape(-1)
    done = batch["next", "done"].reshape(len(batch), -1).any(-1).nonzero()
    return batch[: int(done[0]) + 1] if len(done) else batch


def episode_outcome(batch) -> tuple[float, bool]:
    """Return and success of the episode a batch starts with (success: the object in the goal
    region at the episode's end), :func:`first_episode`'s steps only."""
    episode = first_episode(batch)
    return episode["next", "reward"].sum().item(), bool(episode["next", "is_success"][-1].all())


def evaluate(
    env,
    policy,
    episodes: int,
    max_steps: int,
    video: Path | None,
    before_episode=None,
    seed: int | None = None,
    generators=(),
):
    """Mean return and success rate of ``episodes`` rollouts; the first saved to ``video``.

    ``env`` is seeded with ``seed`` first, so that an evaluation meets the same start states
    in a resumed run as in an uninterrupted one. The global generators and ``generators``
    (the policy's own) are restored afterwards: evaluating leaves the training run as it was.
    """
    saved = rng_state(), [g.get_state() for g in generators]
    try:
        if seed is not None:
            env.set_seed(seed)
        returns, successes = [], []
        with torch.no_grad():
            for k in range(episodes):
                if before_episode is not None:
                    before_episode()
                rollout = env.rollout(max_steps, policy)
                ep_return, success = episode_outcome(rollout)
                returns.append(ep_return)
                successes.append(success)
                if video is not None and k == 0:
                    video.parent.mkdir(exist_ok=True)
                    save_video(rollout["pixels"].numpy(), video)
        return round(sum(returns) / len(returns), 4), sum(successes) / len(successes)
    finally:
        set_rng_state(saved[0])
        for generator, state in zip(generators, saved[1], strict=True):
            generator.set_state(state)


def save_video(frames, path: Path, fps: int = VIDEO_FPS) -> None:
    """Frames ``[T, H, W, 3]`` uint8 (RGB) to an mp4 file."""
    import cv2

    frames = np.asarray(frames)
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    try:
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
