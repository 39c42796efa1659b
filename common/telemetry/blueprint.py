"""What the rerun viewer shows of a run: the blueprint (tabs of views over the whole run), the
name and colour of every scalar series, and the text panel that explains lambda_t and u_t.

Rerun 0.41 plots have no axis titles: each view's name says what its y axis is, in its unit;
the x axis is the env step. Every time-series view spans env steps 0..total_steps (view range
and visible range), so the panels line up whatever the time cursor. A file opens paused, a
live stream follows.

lambda_t, the learner's lambda_t and the normalised disagreement change every step: they are
drawn as faint dots. `blueprint(cfg, live, rolling=True)` (the layout common.telemetry.view
opens a run with) also draws their rolling median (a line) and P10 and P90 (thin lines) over
ROLLING_WINDOW env steps, the series `rolling_entity(raw, stat)` that the view step derives.
"""

from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

from common.algo.guidance import schedule_class
from common.config import RunConfig

TIMELINE = "env_step"
SCENE_TIMELINE = "scene_frame"  # the driving scene's own timeline (common.telemetry.scene)

BLUE, ORANGE, GREEN, RED, PURPLE = (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189)
GREY, LIGHT_BLUE, BROWN, PINK = (150, 150, 150), (130, 180, 230), (140, 86, 75), (227, 119, 194)
ACTOR_COLOURS = [(120, 120, 120), (188, 189, 34), (23, 190, 207), BROWN, PINK]
FAINT_ALPHA = 70  # the raw dots of a rolled series: its colour at this opacity (of 255)

# The series that change every step and get a rolling median and P10/P90 in the view
# (common.telemetry.view derives them as `rolling_entity(raw, stat)`), over ROLLING_WINDOW env
# steps centred on each point of a grid every ROLLING_STRIDE env steps.
ROLLED = ("/guidance/lambda", "/guidance/lambda_used", "/guidance/normalised_u",
          "/disagreement/log10_u")
ROLLING_ROOT = "/rolling"
ROLLING_STATS = {"p10": 10.0, "median": 50.0, "p90": 90.0}  # stat -> percentile
ROLLING_WINDOW = 500
ROLLING_STRIDE = 50


def rolling_entity(raw: str, stat: str) -> str:
    """Where the view step puts a rolled series' statistic: /rolling/<raw path>/<stat>."""
    return f"{ROLLING_ROOT}/{raw.strip('/')}/{stat}"

# entity -> (kind, legend name, colour); "points" series are drawn as dots, "lines" as lines,
# "faint" as small dots at FAINT_ALPHA opacity (the ROLLED series: their rolling median is the line)
SERIES: dict[str, tuple[str, str, tuple[int, int, int]]] = {
    "/returns/eval": ("lines", "eval mean return", BLUE),
    "/returns/eval_min": ("lines", "eval min", LIGHT_BLUE),
    "/returns/eval_max": ("lines", "eval max", LIGHT_BLUE),
    "/eval/collision_rate": ("lines", "eval collision rate", RED),
    "/eval/mean_speed": ("lines", "eval mean speed [m/s]", GREEN),
    "/eval/mean_abs_jerk": ("lines", "eval mean |jerk| [m/s^3]", PURPLE),
    "/guidance/lambda": ("faint", "lambda_t (schedule)", BLUE),
    "/guidance/lambda_used": ("faint", "lambda_t used by the learner", ORANGE),
    "/guidance/lambda_rows_mean": ("lines", "mean lambda_i of a minibatch (per-row)", GREEN),
    "/guidance/lambda_min": ("lines", "lambda_min", GREY),
    "/guidance/lambda_max": ("lines", "lambda_max", GREY),
    "/guidance/warmup_end": ("lines", "end of warmup (W)", RED),
    "/guidance/normalised_u": ("faint", "clip((u-u_lo)/(u_hi-u_lo), 0, 1)", PURPLE),
    "/disagreement/log10_u": ("faint", "log10 u_t", PURPLE),
    "/disagreement/log10_u_lo": ("lines", "log10 u_lo (P10 of warmup)", GREEN),
    "/disagreement/log10_u_hi": ("lines", "log10 u_hi (P90 of warmup)", RED),
    "/disagreement/log10_tau": ("lines", "log10 tau (warmup median)", RED),
    "/loss/critic_loss": ("lines", "critic loss", RED),
    "/loss/q_mean": ("lines", "mean Q", BLUE),
    "/loss/guiding_loss": ("lines", "guiding actor loss", GREEN),
    "/loss/control_loss": ("lines", "control actor loss", ORANGE),
    "/loss/distill_loss": ("lines", "distillation D loss", PURPLE),
    "/loss/distill_gap": ("lines", "||pi_c - D||^2", BROWN),
    "/loss/ensemble_loss": ("lines", "ensemble MSE", PURPLE),
    "/loss/control_entropy": ("lines", "control actor entropy [nats]", ORANGE),
    "/alpha/control": ("lines", "alpha control", ORANGE),
    "/alpha/guiding": ("lines", "alpha guiding", GREEN),
    "/throughput/env_steps_per_s": ("lines", "env steps/s", BLUE),
    "/throughput/updates_per_s": ("lines", "updates/s", ORANGE),
    "/throughput/policy_lag": ("lines", "policy lag [updates]", RED),
    "/throughput/lambda_lag": ("lines", "lambda lag [env steps]", PURPLE),
    "/scene/reward": ("lines", "reward", BLUE),
    "/scene/action/acceleration": ("lines", "action: acceleration [-1, 1]", ORANGE),
    "/scene/action/steering": ("lines", "action: steering [-1, 1]", GREEN),
}
# per-process series: entity prefix -> (kind, legend name prefix)
SERIES_PREFIXES = {"/returns/episode": ("points", "episode return"),
                   "/episodes/crashed": ("points", "training episode crashed (0/1)")}


def series_style(entity: str) -> rr.SeriesLines | rr.SeriesPoints | None:
    """The static legend name and colour of a scalar entity (None: the viewer's defaults)."""
    entity = "/" + entity.lstrip("/")
    if entity.startswith(ROLLING_ROOT + "/"):
        return _rolling_style(entity)
    if entity in SERIES:
        kind, name, colour = SERIES[entity]
    else:
        for prefix, (kind, label) in SERIES_PREFIXES.items():
            if entity == prefix or entity.startswith(prefix + "/"):
                who = entity[len(prefix) + 1:] or "serial"
                index = int(who.rsplit("-", 1)[-1]) if who[-1:].isdigit() else 0
                name, colour = f"{label}, {who}", ACTOR_COLOURS[index % len(ACTOR_COLOURS)]
                break
        else:
            return None
    if kind == "points":
        return rr.SeriesPoints(names=name, colors=colour, marker_sizes=2.0)
    if kind == "faint":
        return rr.SeriesPoints(names=f"{name}, each step", colors=(*colour, FAINT_ALPHA),
                               marker_sizes=1.0)
    # no averaging of values that share a pixel: the warmup marker is two values at one step
    return rr.SeriesLines(names=name, colors=colour, widths=1.5, aggregation_policy="Off")


def _rolling_style(entity: str) -> rr.SeriesLines | None:
    """A rolled series' median: a line in its colour; P10 and P90: thin lines, paler."""
    raw, _, stat = entity[len(ROLLING_ROOT):].rpartition("/")
    if raw not in SERIES or stat not in ROLLING_STATS:
        return None
    _, name, colour = SERIES[raw]
    if stat == "median":
        return rr.SeriesLines(names=f"{name}, rolling median ({ROLLING_WINDOW} env steps)",
                              colors=colour, widths=2.0, aggregation_policy="Off")
    pale = tuple(c + (255 - c) * 2 // 5 for c in colour)
    return rr.SeriesLines(names=f"{name}, rolling {stat.upper()}", colors=pale, widths=1.0,
                          aggregation_policy="Off")


def _series(name: str, contents: list[str], total: int, legend: str | None = "RightTop",
            y_range: tuple[float, float] | None = None) -> rrb.TimeSeriesView:
    """A time-series view over env steps 0..total; `legend` None: no legend (one series)."""
    return rrb.TimeSeriesView(
        name=name, origin="/", contents=contents,
        axis_x=rrb.TimeAxis(view_range=rr.TimeRange(
            start=rrb.TimeRangeBoundary.absolute(seq=0),
            end=rrb.TimeRangeBoundary.absolute(seq=total))),
        axis_y=rrb.ScalarAxis(range=y_range) if y_range else None,
        plot_legend=rrb.PlotLegend(corner=legend) if legend else rrb.PlotLegend(visible=False),
        time_ranges=[rrb.VisibleTimeRange(
            TIMELINE, start=rrb.TimeRangeBoundary.absolute(seq=0),
            end=rrb.TimeRangeBoundary.absolute(seq=total))])


def blind_spells(pomdp) -> str:
    """The blackout mode's blind spells, for the run's description (empty otherwise)."""
    if pomdp.occlusion_mode != "blackout":
        return ""
    return (f"; blind spells of mean {pomdp.mean_blind_steps:g} steps every "
            f"{pomdp.mean_clear_steps:g} clear ones on mean: occlusion p "
            f"{pomdp.blind_occlusion_prob:g}, noise sigma {pomdp.blind_noise_std:g}")


def memory(cfg: RunConfig) -> str:
    """What carries memory besides h_t: GRU-SAC's recurrent actor and critic, or nothing."""
    rec = cfg.recurrent
    return (f", and separate GRUs of {rec.gru_size} in the actor and the critic over "
            f"(o_t, a_t-1, r_t-1), trained on {rec.sequence_length}-step subsequences"
            if rec.enabled else "")


def about_text(cfg: RunConfig) -> str:
    """Markdown for the text panel: what lambda_t and u_t are, and this run's config."""
    g, tr = cfg.guidance, cfg.train
    schedule = schedule_class(g).describe(g)
    ensemble = (f"N = {cfg.ensemble.num_members} forward models predicting the next "
                f"{'observation' if cfg.ensemble.target == 'obs' else 'state'}"
                if cfg.ensemble.enabled else "none")
    return f"""# Run {cfg.run_id}

**method** {cfg.method} · **POMDP level** {cfg.pomdp.level} (noise sigma {cfg.pomdp.sigma:g},
occlusion p {cfg.pomdp.p_occlude:g}, {cfg.pomdp.occlusion_mode}{blind_spells(cfg.pomdp)}) · **env** {cfg.env.env_id}
· **seed** {tr.seed} · **steps** {tr.total_steps}

**K** = {cfg.pomdp.history_length} observations in h_t{memory(cfg)} · **N**: {ensemble} ·
**W** = {g.warmup_steps} warmup steps · eval every {tr.eval_every} steps over {tr.eval_episodes} episodes

## u_t, the ensemble disagreement (paper Eq. 4)

u_t = 2/(N(N-1)) sum_(i<j) ||f_i(h_t, a_t) - f_j(h_t, a_t)||^2: how much the N forward models
disagree about the next observation. High where the agent has little experience.

## lambda_t, the weight of the distillation term (paper Eq. 5)

The control actor minimises its SAC loss plus lambda_t ||pi_c(h_t) - D(h_t)||^2. This run's
schedule: {schedule}. The *guidance* panel shows lambda_t beside the normalised disagreement
it is a linear function of; *disagreement* shows log10 u_t against u_lo and u_hi.

## The driving scene

Tab *driving scene*, timeline `{SCENE_TIMELINE}`: the first episode of every evaluation, ego
in green, the 4 observed neighbours' true boxes in blue (grey when occluded) and what the
control actor observes of them in orange.
"""


def blueprint(cfg: RunConfig, live: bool, rolling: bool = False) -> rrb.Blueprint:
    """The run's layout: the story first (returns, guidance, disagreement, eval metrics, text),
    then losses, throughput and the driving scene. `rolling`: the guidance panels also show the
    rolling median and P10/P90 of their ROLLED series (the view step's derived series; a
    process's own recording has none)."""
    total, g = cfg.train.total_steps, cfg.guidance
    lam_top = max(g.lambda_max, g.lambda_fixed) * 1.1 or 1.0
    lam_name = ("lambda_t (blue; learner's: orange) between lambda_min and lambda_max (grey); "
                "end of warmup (red)")
    u_name = ("normalised disagreement clip((u-u_lo)/(u_hi-u_lo), 0, 1) (purple); end of "
              "warmup (red)")
    lam_contents = ["/guidance/**", "- /guidance/normalised_u"]
    u_contents = ["/guidance/normalised_u", "/guidance/warmup_end"]
    if rolling:
        summary = f"{ROLLING_WINDOW}-step rolling median and P10/P90 over faint per-step dots"
        lam_name = (f"lambda_t, {summary} (blue; learner's: orange, its median only); "
                    "lambda_min, lambda_max (grey); end of warmup (red)")
        u_name = (f"normalised disagreement clip((u-u_lo)/(u_hi-u_lo), 0, 1), {summary} "
                  "(purple); end of warmup (red)")
        # the learner's lambda_t is the schedule's a few steps late: its median alone
        lam_contents += [f"{ROLLING_ROOT}/guidance/lambda/**",
                         rolling_entity("/guidance/lambda_used", "median")]
        u_contents += [f"{ROLLING_ROOT}/guidance/normalised_u/**"]
        u_log_name = f"log10 disagreement u_t (Eq. 4), {summary}, with u_lo and u_hi"
        u_log_contents = ["/disagreement/**", f"{ROLLING_ROOT}/disagreement/log10_u/**"]
    else:
        u_log_name = "log10 disagreement u_t (Eq. 4) with u_lo and u_hi"
        u_log_contents = ["/disagreement/**"]
    story = rrb.Horizontal(
        rrb.Vertical(
            _series("returns per episode (training actors) and eval mean, min, max",
                    ["/returns/episode/**", "/returns/eval", "/returns/eval_min",
                     "/returns/eval_max"], total, legend="LeftTop"),
            rrb.Horizontal(
                _series(lam_name, lam_contents, total, legend=None, y_range=(-0.02, lam_top)),
                _series(u_name, u_contents, total, legend=None, y_range=(-0.02, 1.05))),
            _series(u_log_name, u_log_contents, total, legend="LeftBottom"),
            rrb.Horizontal(
                _series("eval collision rate (fraction of episodes, red); training episodes "
                        "that crashed (1) or not (0), grey dots",
                        ["/eval/collision_rate", "/episodes/crashed/**"], total, legend=None,
                        y_range=(-0.05, 1.05)),
                _series("eval mean speed [m/s]", ["/eval/mean_speed"], total, legend=None),
                _series("eval mean |jerk| [m/s^3]", ["/eval/mean_abs_jerk"], total,
                        legend=None)),
            row_shares=[3, 2, 2, 2]),
        rrb.TextDocumentView(origin="/about", name="what lambda_t and u_t are; this run"),
        column_shares=[4, 1], name="story")
    losses = rrb.Grid(
        _series("critic loss and mean Q", ["/loss/critic_loss", "/loss/q_mean"], total,
                legend="LeftTop"),  # Q rises to the right
        _series("actor losses", ["/loss/guiding_loss", "/loss/control_loss"], total),
        _series("distillation: D loss and ||pi_c - D||^2",
                ["/loss/distill_loss", "/loss/distill_gap"], total),
        _series("ensemble forward-model MSE", ["/loss/ensemble_loss"], total, legend=None),
        _series("entropy temperatures alpha", ["/alpha/**"], total),
        _series("control actor entropy [nats]", ["/loss/control_entropy"], total, legend=None),
        grid_columns=3, name="losses")
    throughput = rrb.Vertical(
        _series("throughput [per second]", ["/throughput/env_steps_per_s",
                                            "/throughput/updates_per_s"], total,
                legend="RightBottom"),
        _series("lag: policy [updates], lambda [env steps]",
                ["/throughput/policy_lag", "/throughput/lambda_lag"], total),
        name="throughput")
    scene = rrb.Vertical(
        rrb.Spatial2DView(origin="/scene/road", name="driving scene (metres, ego frame; switch "
                          f"the timeline to {SCENE_TIMELINE} to scrub an evaluation episode)",
                          visual_bounds=rrb.VisualBounds2D(x_range=(-30.0, 90.0),
                                                           y_range=(-8.0, 20.0))),
        rrb.Horizontal(
            rrb.TextDocumentView(origin="/scene/info", name="this frame"),
            rrb.TimeSeriesView(origin="/scene", contents=["/scene/reward", "/scene/action/**"],
                               name="reward (blue), acceleration (orange), steering (green) "
                                    "per frame", plot_legend=rrb.PlotLegend(visible=False)),
            column_shares=[1, 2]),
        row_shares=[2, 1], name="driving scene")
    return rrb.Blueprint(
        rrb.Tabs(story, losses, throughput, scene, active_tab=0),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE,
                      play_state="following" if live else "paused"))
