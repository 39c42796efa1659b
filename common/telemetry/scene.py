"""The driving scene in rerun: one evaluation episode, frame by frame, top-down in the ego's
frame (x along the road relative to the ego, y across it, metres).

Every road vehicle is a grey box and the ego a green one (red once crashed). The 4 observed
neighbours (rows 1-4 of the Kinematics state, sorted by distance) are drawn where they truly
are (blue; dark grey while occluded) and where the control actor's observation o_t puts them
(orange boxes joined to the true ones by a line): what noise and occlusion hide. Each frame also
has the action, the reward and a line of text. Frames go on the `scene_frame` timeline (one
count across the process's scenes) and on `env_step` at the evaluation's label.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from common.config import STRAIGHT_ENV_IDS, RunConfig
from common.env.pomdp import PomdpEnv, Step, in_metres
from common.env.spec import KINEMATIC_FEATURES
from common.telemetry import blueprint as layout
from common.telemetry.recorder import Telemetry

WINDOW_M = (-60.0, 140.0)  # the x range drawn, relative to the ego
EGO, CRASHED, TRUE, OCCLUDED, OBSERVED = ((44, 160, 44), (214, 39, 40), (31, 119, 180),
                                          (90, 90, 90), (255, 127, 14))
OTHER, LANE, STRIPE = (170, 170, 170), (230, 230, 230), (130, 130, 130)
STRIPED = 1  # highway_env.road.lane.LineType.STRIPED; NONE is 0


class SceneLogger:
    """Logs episodes' scenes to a process's telemetry: `begin`, `frame` after every env step,
    `end`. Frames are buffered and sent as columns at `end` (one call per entity per episode),
    which keeps the cost a small share of the episode's own."""

    def __init__(self, telemetry: Telemetry, rows: int, features: int):
        self.tel, self.rows, self.features = telemetry, rows, features
        self.frames = 0
        self.styled = False
        self.label = 0
        self.buffer: dict[str, list] = {}

    def begin(self, env: PomdpEnv, label: int) -> None:
        """A new episode, scored for the evaluation at env step `label`."""
        self.label = label
        self.buffer = {key: [] for key in ("boxes", "noise", "text", "reward", "accel", "steer")}
        if not self.styled:
            self.styled = True
            self._log_statics(env)

    def _log_statics(self, env: PomdpEnv) -> None:
        """Lane markings (straight lanes along x; striped lines drawn thinner) and the drawing
        style of the per-frame entities."""
        solid, striped = [], []
        for lane in env.env.unwrapped.road.network.lanes_list():
            y = float(lane.start[1])
            for side, kind in zip((-1, 1), lane.line_types):
                if kind:
                    edge = y + side * lane.width / 2
                    (striped if kind == STRIPED else solid).append([[WINDOW_M[0], edge],
                                                                    [WINDOW_M[1], edge]])
        tel = self.tel
        tel.log("scene/road/lanes", rr.LineStrips2D(solid, colors=LANE, radii=0.25,
                                                    draw_order=0.0), static=True)
        if striped:
            tel.log("scene/road/lane_stripes", rr.LineStrips2D(
                striped, colors=STRIPE, radii=0.1, draw_order=0.0), static=True)
        tel.log("scene/road/vehicles", rr.Boxes2D.from_fields(radii=0.3, draw_order=1.0),
                static=True)
        tel.log("scene/road/noise", rr.LineStrips2D.from_fields(colors=OBSERVED, radii=0.15,
                                                                draw_order=2.0), static=True)
        tel.log("scene/info", rr.TextDocument.from_fields(media_type="text/markdown"),
                static=True)
        for entity in ("scene/reward", "scene/action/acceleration", "scene/action/steering"):
            tel.log(entity, layout.series_style(entity), static=True)

    def frame(self, env: PomdpEnv, action: np.ndarray, out: Step) -> None:
        """Record the scene after one env step: vehicles, neighbours true and observed, info."""
        ego = env.env.unwrapped.vehicle
        ego_x, ego_y = float(ego.position[0]), float(ego.position[1])
        half = (ego.LENGTH / 2, ego.WIDTH / 2)
        obs_type = env.env.unwrapped.observation_type
        state = in_metres(obs_type, out.state.reshape(self.rows, self.features))
        observed = in_metres(obs_type, out.history[-self.rows * self.features:]
                             .reshape(self.rows, self.features))
        occluded = env.obs_model.occluded
        boxes: list[tuple] = []  # (center, half size, colour, label)
        for v in env.env.unwrapped.road.vehicles:
            dx = float(v.position[0]) - ego_x
            if v is not ego and WINDOW_M[0] <= dx <= WINDOW_M[1]:
                boxes.append(((dx, float(v.position[1])), (v.LENGTH / 2, v.WIDTH / 2), OTHER, ""))
        noise, hidden = [], 0
        for k in range(1, self.rows):
            if state[k, 0] < 0.5:
                continue  # no vehicle in this row
            true = (state[k, 1], ego_y + state[k, 2])
            if occluded[k]:
                hidden += 1
                boxes.append((true, half, OCCLUDED, f"n{k} occluded"))
                continue
            seen = (observed[k, 1], ego_y + observed[k, 2])
            boxes.append((true, half, TRUE, f"n{k}"))
            boxes.append((seen, half, OBSERVED, f"n{k} seen"))
            noise.append([true, seen])
        boxes.append(((0.0, ego_y), half, CRASHED if out.crashed else EGO,
                      "ego CRASHED" if out.crashed else "ego"))
        b = self.buffer
        b["boxes"].append(boxes)
        b["noise"].append(noise)
        b["text"].append(
            f"**eval at env step {self.label}**, frame {len(b['text'])}\n\n"
            f"action: acceleration {action[0]:+.2f}, steering {action[1]:+.2f}\n\n"
            f"reward {out.reward:.3f} · speed {out.speed:.1f} m/s · {hidden} of the "
            f"observed neighbours occluded" + (" · **BLIND SPELL**" if out.blind else "")
            + (" · **CRASHED**" if out.crashed else ""))
        b["reward"].append(out.reward)
        b["accel"].append(float(action[0]))
        b["steer"].append(float(action[1]))

    def end(self) -> None:
        """Send the episode's frames, as columns on `scene_frame` and `env_step`."""
        b = self.buffer
        n = len(b["text"])
        if n == 0:
            return
        indexes = [rr.TimeColumn(layout.SCENE_TIMELINE, sequence=range(self.frames, self.frames + n)),
                   rr.TimeColumn(layout.TIMELINE, sequence=[self.label] * n)]
        self.frames += n
        flat = [box for frame in b["boxes"] for box in frame]
        columns = {
            "scene/road/vehicles": rr.Boxes2D.columns(
                centers=[x[0] for x in flat], half_sizes=[x[1] for x in flat],
                colors=[x[2] for x in flat], labels=[x[3] for x in flat],
            ).partition([len(frame) for frame in b["boxes"]]),
            "scene/road/noise": rr.LineStrips2D.columns(
                strips=[strip for frame in b["noise"] for strip in frame],
            ).partition([len(frame) for frame in b["noise"]]),
            "scene/info": rr.TextDocument.columns(text=b["text"]),
            "scene/reward": rr.Scalars.columns(scalars=b["reward"]),
            "scene/action/acceleration": rr.Scalars.columns(scalars=b["accel"]),
            "scene/action/steering": rr.Scalars.columns(scalars=b["steer"]),
        }
        for entity, cols in columns.items():
            self.tel.send_columns(entity, indexes, cols)
        self.buffer = {key: [] for key in b}


def scene_logger(cfg: RunConfig, telemetry: Telemetry) -> SceneLogger | None:
    """The evaluation's scene logger, or None when `train.eval_scene` is off."""
    if not cfg.train.eval_scene or cfg.env.env_id not in STRAIGHT_ENV_IDS:
        return None  # the scene draws straight lanes only
    return SceneLogger(telemetry, cfg.env.observed_vehicles, len(KINEMATIC_FEATURES))
