"""An MP4 of a policy driving: highway-env's own rendering (rgb_array) of one evaluation
episode, each vehicle the control actor cannot see this step (occluded in o_t) outlined in red.
Used by `make eval VIDEO=out.mp4` (experiments.evaluate); needs the `video` extra (imageio
with its ffmpeg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.config import RunConfig
from common.env.pomdp import PomdpEnv, in_metres
from common.env.sight import VEHICLE_HALF
from common.run.acting import ActingPolicy, RecurrentMemory

OCCLUDED_RGB = (230, 30, 30)
OUTLINE_PX = 2


def mark(frame: np.ndarray, env: PomdpEnv, state: np.ndarray, occluded: np.ndarray) -> None:
    """Outline in `frame` (H x W x 3, in place) the vehicles of the occluded rows of `state`."""
    unwrapped = env.env.unwrapped
    surface = unwrapped.viewer.sim_surface
    rows = in_metres(unwrapped.observation_type, state)
    ego = unwrapped.vehicle.position
    half_x, half_y = surface.pix(VEHICLE_HALF[0]), max(surface.pix(VEHICLE_HALF[1]), 2)
    height, width = frame.shape[:2]
    for k in np.flatnonzero(occluded):
        if k == 0 or rows[k, 0] < 0.5:
            continue
        cx, cy = surface.pos2pix(ego[0] + rows[k, 1], ego[1] + rows[k, 2])
        x0, x1 = np.clip([cx - half_x, cx + half_x], 0, width - 1)
        y0, y1 = np.clip([cy - half_y, cy + half_y], 0, height - 1)
        for ys, xs in (((y0, y0 + OUTLINE_PX), (x0, x1)), ((y1 - OUTLINE_PX, y1), (x0, x1)),
                       ((y0, y1), (x0, x0 + OUTLINE_PX)), ((y0, y1), (x1 - OUTLINE_PX, x1))):
            frame[ys[0]:ys[1] + 1, xs[0]:xs[1] + 1] = OCCLUDED_RGB


def record(cfg: RunConfig, policy: ActingPolicy, path: Path, seed: int) -> int:
    """Drive one episode seeded `seed` with the deterministic control actor and write it to
    `path` at the policy's frequency; returns the number of frames."""
    import imageio.v2 as imageio  # the video extra

    env = PomdpEnv(cfg.env, cfg.pomdp, seed, render_mode="rgb_array")
    memory = RecurrentMemory(policy) if policy.recurrent else None
    frames = []
    try:
        _, history = env.reset(seed=seed)
        frames.append(env.env.render())
        while True:
            observed = history[None]
            action = (memory.act([0], observed) if memory is not None
                      else policy.act_batch(observed, deterministic=True))[0]
            out = env.step(action)
            frame = np.ascontiguousarray(env.env.render())
            mark(frame, env, out.state.reshape(env.obs_model.occluded.size, -1),
                 env.obs_model.occluded)
            frames.append(frame)
            if memory is not None:
                memory.observe(0, action, out.reward)
            history = out.history
            if out.terminated or out.truncated:
                break
    finally:
        env.close()
    imageio.mimwrite(Path(path), frames, fps=cfg.env.policy_frequency, macro_block_size=1)
    return len(frames)
