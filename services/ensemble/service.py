"""The ensemble service: scores every incoming transition with the disagreement u_t of the N
forward models (paper Eq. 4), trains them on its own replay (one step per transition, as in
Algorithm 1), calibrates over the warmup and publishes lambda_t with u_t, u_lo, u_hi.
"""

from __future__ import annotations

import time
from typing import Any

from common import builder
from common.service import WAIT_NOTICE_S, ServiceContext
from common.telemetry import log10_or_nan


class EnsembleService:
    def __init__(self, argv: list[str] | None = None):
        self.env_step = 0
        self.last: dict[str, Any] = {}
        self.ctx = ServiceContext("ensemble", argv, __doc__ or "", self.counters)
        ctx, cfg = self.ctx, self.ctx.cfg
        builder.seed_process(cfg.train.seed, cfg.train.torch_threads)
        self.ensemble = builder.make_ensemble(cfg)
        self.schedule = builder.make_schedule(cfg)
        self.transitions = ctx.node.inbox(ctx.keys.all_transitions, ctx.schemas.transitions)
        self.lambda_tx = ctx.node.publisher(ctx.keys.lam)
        ctx.ready()

    def counters(self) -> dict[str, Any]:
        return {"env_steps": self.env_step, "updates": self.ensemble.updates, **self.last}

    def _score(self, arrays: dict[str, Any]) -> None:
        ctx, cfg = self.ctx, self.ctx.cfg
        u_batch = self.ensemble.observe(arrays)
        for u in u_batch:
            if self.env_step >= cfg.train.total_steps:
                break  # the surplus of the run is not scored; the last lambda still goes out
            u = float(u)
            lam = self.schedule(self.env_step, u)
            calib = self.schedule.calibration()
            self.ensemble.train_step()
            scalars = {"guidance/lambda": lam, "disagreement/log10_u": log10_or_nan(u)}
            for key, value in calib.items():
                scalars[f"disagreement/log10_{key}"] = log10_or_nan(value)
            ctx.telemetry.scalars(self.env_step, scalars)
            self.last = {"lambda": lam, "u": u, "u_lo": calib.get("u_lo"), "u_hi": calib.get("u_hi")}
            self.env_step += 1
        calibrated = bool(self.schedule.calibration()) or not self.schedule.needs_disagreement
        ctx.publish(self.lambda_tx, ctx.schemas.lam, {
            "env_step": self.env_step, "calibrated": calibrated, **self.last})

    def run(self) -> None:
        ctx = self.ctx
        notice = time.monotonic()
        try:
            while not ctx.node.stop.is_set():
                messages = self.transitions.drain(limit=4)
                for msg in messages:
                    self._score(msg.arrays)
                if not messages:
                    time.sleep(0.002)
                    if self.env_step == 0 and time.monotonic() - notice > WAIT_NOTICE_S:
                        ctx.say(f"waiting for transitions on {ctx.keys.all_transitions}")
                        notice = time.monotonic()
        finally:
            ctx.close()
