"""The ensemble service's work per transition against its compute bound, one torch thread.

Per message of 8 transitions the service scores them (Eq. 4) and takes one training step of
the N members per transition; this times that loop (CPU time, median of 5 rounds) on a
replay of 5,000 random rows, counts its FLOPs (torch.utils.flop_counter), its share of time
in matmuls (the profiler), and the rate of its own 8 batched matmul shapes replayed back to
back: the compute bound is the FLOPs over that rate.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile
from torch.utils.flop_counter import FlopCounterMode

from common.config import preset
from common.env.spec import dims
from common.run import builder

MESSAGE_ROWS = 8  # transitions per message (cluster.publish_every)
MATMULS = ("aten::bmm", "aten::baddbmm", "aten::mm", "aten::addmm")


def step_shapes(members: int, batch: int, widths: list[int]) -> list[tuple[tuple, tuple]]:
    """The batched matmuls of one training step: the forward's, dW of every layer, dx of all
    but the first."""
    layers = list(zip(widths[:-1], widths[1:]))
    forward = [((members, batch, a), (members, a, b)) for a, b in layers]
    d_weights = [((members, a, batch), (members, batch, b)) for a, b in layers]
    d_inputs = [((members, batch, b), (members, b, a)) for a, b in layers[1:]]
    return forward + d_weights + d_inputs


def measure(rounds: int = 5, messages: int = 50) -> dict[str, Any]:
    """CPU ms and MFLOP per transition, matmul share, the matmul rate and the bound."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        cfg = preset("bagsac", level="severe", env_id="highway-v0").validate()
        ensemble = builder.make_ensemble(cfg)
        rng = np.random.default_rng(0)
        w = dims(cfg)
        rows = {"history": rng.normal(size=(5000, w.history)).astype(np.float32),
                "action": rng.uniform(-1, 1, (5000, w.action)).astype(np.float32),
                "next_history": rng.normal(size=(5000, w.history)).astype(np.float32),
                "next_state": rng.normal(size=(5000, w.state)).astype(np.float32)}
        ensemble.observe(rows)
        message = {k: v[:MESSAGE_ROWS] for k, v in rows.items()}

        def handle() -> None:
            ensemble.observe(message)
            for _ in range(MESSAGE_ROWS):
                ensemble.train_step()

        for _ in range(30):
            handle()
        with FlopCounterMode(display=False) as counter:
            handle()
        flops = counter.get_total_flops() / MESSAGE_ROWS
        seconds = []
        for _ in range(rounds):
            start = time.thread_time()
            for _ in range(messages):
                handle()
            seconds.append((time.thread_time() - start) / (messages * MESSAGE_ROWS))
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(20):
                handle()
        events = prof.key_averages()
        share = (sum(e.self_cpu_time_total for e in events if e.key in MATMULS)
                 / sum(e.self_cpu_time_total for e in events))
        ens = cfg.ensemble
        widths = [w.history + w.action] + [ens.hidden_size] * ens.num_layers + [w.state]
        operands = [(torch.randn(a), torch.randn(b))
                    for a, b in step_shapes(ens.num_members, ens.batch_size, widths)]
        matmul_flops = sum(2 * a.shape[0] * a.shape[1] * a.shape[2] * b.shape[2] for a, b in operands)
        for _ in range(20):
            for a, b in operands:
                torch.bmm(a, b)
        start = time.thread_time()
        for _ in range(200):
            for a, b in operands:
                torch.bmm(a, b)
        rate = 200 * matmul_flops / (time.thread_time() - start)
    finally:
        torch.set_num_threads(threads)
    per = statistics.median(seconds)
    return {"cpu_ms_per_transition": per * 1e3, "mflop_per_transition": flops / 1e6,
            "matmul_share": share, "matmul_gflop_per_s": rate / 1e9,
            "compute_bound_ms": flops / rate * 1e3, "of_bound": flops / rate / per}
