"""`python -m bench.scene_cost [ENV] [EVALS]`: what logging the driving scene costs the eval
actor. Evaluations of the paper's protocol (5 episodes, the scene for the first) in one process
on one torch thread, as the eval actor runs them. The scene's cost is the main
thread's time inside SceneLogger.frame/end plus all the CPU time of the process's other threads
(rerun's encoder and file writer: nothing else logs here) up to the closed file; its share is
that over the evaluations' CPU time. (Timing evaluations with and without the scene against
each other is no measure on a busy machine: with no scene in either, they differ by 6%.)"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import torch

from common.config import preset
from common.run import builder
from common.run.acting import ActingPolicy, evaluate
from common.telemetry.recorder import Telemetry
from common.telemetry.scene import scene_logger


def main(env_id: str = "highway-fast-v0", evals: int = 16) -> None:
    torch.set_num_threads(1)  # as the eval actor (train.torch_threads)
    cfg = preset("bagsac", level="moderate", env_id=env_id, total_steps=50_000).validate()
    tel = Telemetry(Path(tempfile.mkdtemp()), "actor-eval", "scene-cost")
    policy, envs, scene = ActingPolicy.fresh(cfg), builder.make_eval_envs(cfg), scene_logger(cfg, tel)
    inside = [0.0]

    def timed(fn):
        def wrapper(*args):
            start = time.process_time()
            fn(*args)
            inside[0] += time.process_time() - start
        return wrapper
    scene.frame, scene.end = timed(scene.frame), timed(scene.end)
    process0, thread0 = time.process_time(), time.thread_time()
    for r in range(evals):
        evaluate(policy, envs, cfg, builder.eval_base_seed(cfg), scene, r)
    tel.close()
    on = time.process_time() - process0
    others = on - (time.thread_time() - thread0)
    cost = inside[0] + others
    print(f"{env_id}: {evals} evaluations x {cfg.train.eval_episodes} episodes, "
          f"{scene.frames} scene frames ({cost / scene.frames * 1e3:.3f} ms CPU each): scene "
          f"{cost:.2f} s (SceneLogger {inside[0]:.2f} s + rerun threads {others:.2f} s) = "
          f"{cost / on:.1%} of the evaluations' {on:.2f} s")


if __name__ == "__main__":
    main(*(sys.argv[1:2] or []), *(int(a) for a in sys.argv[2:3]))
