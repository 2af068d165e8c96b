"""The main job: tele-operated cup pickup, proactive versus reactive, with the time saved.

An episode: TIAGo stands back from the cup table (the base 0.5 m from the table's edge, arm
tucked). At t = 0 the user starts reaching for a cup in the HMD view (a recording, or a
fresh reach of the simulated user). The hand frames stream at 30 fps across a channel with
one-way latency and jitter into an intent estimator (``--estimator``, ``intent.estimators``:
by default ``auto``, gaze-fusion where the trial has the HMD's eye tracker's gaze, else the
streaming IEN), which also sees the robot's current view through the learned
affordance network. The end of the user's reach is the user's explicit
confirmation of the target (cup and grasp); it crosses the same channel.

Modes (``--reactive`` / ``--proactive`` / ``--oracle`` / ``--hedge``; ``--compare`` runs
several on the same trials; one mode other than reactive, without ``--compare``, is followed
on every trial by a reactive episode, the baseline of the time saved, unless ``--no-baseline``):

* reactive: the robot waits for the confirmation, then plans and moves.
* proactive: once a cup's probability exceeds ``th_target`` (on ``commit_frames``
  consecutive frames, default 2) the robot starts toward that cup's predicted grasp
  (pre-grasp, then grasp pose); when the estimate changes it re-targets online (Ruckig, from
  the current position, velocity and acceleration, joining the new cup's path planned from
  rest). The hand closes
  only after the confirmation has arrived, and only on the confirmed cup: a wrong early
  commit costs time, never a wrong grasp.
* oracle: the target is known at t = 0 (the message still has the channel's latency): the
  bound of what any estimator can save.
* hedge: before any cup crosses the threshold, the robot moves toward a configuration that
  serves the likely cups (the probability-weighted mean of their pre-grasp configurations),
  then commits as proactive does.

Completion time: t = 0 until the confirmed cup's bottom is 5 cm above where it stood.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from control.plan_clock import PLAN_CLOCKS
from scenarios.config import ADAPTIVE, ESTIMATE_MODES, MODES, PickupConfig, PickupError
from scenarios.episode import Models, run_episode
from scenarios.jsonable import json_default
from scenarios.media import EpisodeLog, VideoWriter, plot_episode
from scenarios.report import format_blocks, format_table, summary_of
from scenarios.rerun_log import chain
from sim.cli import OneLineArgumentParser, check_output_file, one_thread_per_process
from sim.gaze import add_tracker_flags


# ----------------------------------------------------------------------------- trials and models
def load_trials(cfg: PickupConfig) -> list[dict]:
    from sim.recording import RecordingError, load_trial

    if cfg.source.recordings is not None:
        path = Path(cfg.source.recordings)
        if path.is_dir():
            files = sorted(path.glob("*.npz"))
            if not files:
                raise PickupError(f"--recordings {path}: no .npz trial files in this folder")
        elif path.is_file():
            files = [path]
        else:
            raise PickupError(f"--recordings {path}: no such file or folder")
        trials = []
        for f in files[: cfg.source.trials]:
            try:
                trials.append(load_trial(f))
            except RecordingError as exc:
                raise PickupError(str(exc)) from None
        return trials
    from sim.trial_maker import RecordConfig, TrialMaker

    maker = TrialMaker(RecordConfig(out=Path("unused"), seed=cfg.source.seed, trials=cfg.source.trials, user=cfg.source.user),
                       gaze_settings=cfg.gaze.style_settings())
    try:
        return [maker.make(cfg.source.seed, i) for i in range(cfg.source.trials)]
    finally:
        maker.close()


# ----------------------------------------------------------------------------- models
def load_models(cfg: PickupConfig) -> Models:
    """The estimators of the modes that read one, and the learned affordance network; PickupError
    (one line) for a bad estimator, state or checkpoint. (The thread counts are the CLI's:
    ``sim.cli.one_thread_per_process`` in ``main``.)"""
    from intent.adapt import AdaptationError
    from intent.estimators import EstimatorError, make_estimator
    from intent.motion_adapt import MotionAdaptationError

    def build():  # one per mode that reads an estimate (Models.estimator_for)
        try:
            return make_estimator(cfg.estimator.name, checkpoint=cfg.estimator.checkpoint,
                                  horizon_frames=cfg.estimator.ien_horizon_frames or None, switch_frame=cfg.estimator.switch_frame,
                                  adapt_state=cfg.estimator.adapt_state, adapt=cfg.estimator.adapt, motion_checkpoint=cfg.estimator.motion_checkpoint)
        except EstimatorError as exc:
            raise PickupError(f"--estimator {cfg.estimator.name}: {exc}") from None
        except (AdaptationError, MotionAdaptationError) as exc:  # (ValueErrors: before the checkpoint's)
            raise PickupError(f"--adapt-state: {exc}") from None
        except (OSError, ValueError) as exc:  # the IEN's checkpoint
            raise PickupError(f"--checkpoint {cfg.estimator.checkpoint}: {exc}") from None

    models = Models(build, None)
    # built now, so that a bad estimator or state stops the run before any episode (whatever the
    # modes, as when one estimator served them all)
    for mode in [m for m in ESTIMATE_MODES if m in cfg.modes()] or ["proactive"]:
        models.estimator_for(mode)
    if cfg.affordance.labels == "learned":
        from intent.affordance_net import AffordanceNet

        try:
            models.affordance_net = AffordanceNet.from_pretrained(cfg.affordance.checkpoint)
        except (OSError, ValueError) as exc:
            raise PickupError(f"affordance checkpoint {cfg.affordance.checkpoint}: {exc}") from None
    return models


# ----------------------------------------------------------------------------- CLI
def estimator_help() -> str:
    from intent.estimators import BUILTIN, describe

    told = [name for name, cls in BUILTIN.items() if getattr(cls, "needs_target", False)]
    lines = "; ".join(f"{name}: {line}" for name, line in describe().items())
    return (f"the intent estimator (default auto: gaze-fusion where the trial has gaze, else ien; --checkpoint picks "
            f"the IEN's checkpoint). {lines}. {' and '.join(told)} "
            "are told the target (robustness tests of the robot, not estimators). module:Class: your own class "
            "(reset(perception), step(frame) -> per-cup probabilities; intent.estimators), built with no arguments")


def add_setting_flags(ap, d: PickupConfig | None = None) -> None:
    """The flags of every episode setting and of the run's outputs that ``scenarios.live`` shares
    (one definition: its parser adds these, then its own)."""
    d = (d or PickupConfig()).settings()  # the defaults by flag name
    ap.add_argument("--trials", type=int, default=d["trials"])
    ap.add_argument("--seed", type=int, default=d["seed"])
    ap.add_argument("--estimator", default=d["estimator"], metavar="NAME|module:Class", help=estimator_help())
    ap.add_argument("--switch-frame", type=int, default=d["switch_frame"],
                    help="late-switch: the first hand frame (1-based) that names the target")
    ap.add_argument("--checkpoint", type=Path, default=d["checkpoint"],
                    help="IEN checkpoint folder (--estimator ien, ien-adaptive)")
    ap.add_argument("--motion-checkpoint", type=Path, default=None, metavar="DIR",
                    help="--estimator motion / fusion: their folder (default: the shipped checkpoints/motion, "
                         "checkpoints/fusion; fusion's IEN is --checkpoint)")
    ap.add_argument("--adapt", action="store_true",
                    help="--estimator motion / fusion: adapt the motion model's per-operator parameters (reach gain, "
                         "path bow) after each confirmed pick; a mode's trials are one operator's session")
    ap.add_argument("--adapt-state", type=Path, default=None, metavar="DIR",
                    help=f"--estimator {ADAPTIVE} (or motion / fusion with --adapt): start from this operator's saved "
                         "adaptation state (else from the checkpoint alone)")
    ap.add_argument("--save-adapt-state", type=Path, default=None, metavar="DIR",
                    help=f"--estimator {ADAPTIVE} (or motion / fusion with --adapt): after the run, write the proactive "
                         "mode's operator state here (every confirmed reach learnt; --adapt-state DIR goes on from it)")
    ap.add_argument("--affordance-checkpoint", type=Path, default=d["affordance_checkpoint"])
    ap.add_argument("--affordance", choices=("learned", "oracle"), default=d["affordance"])
    ap.add_argument("--th-target", type=float, default=d["th_target"])
    ap.add_argument("--latency-ms", type=float, default=d["latency_ms"])
    ap.add_argument("--jitter-ms", type=float, default=d["jitter_ms"])
    ap.add_argument("--ien-frames", type=int, default=d["ien_frames"])
    ap.add_argument("--ien-horizon-frames", type=int, default=d["ien_horizon_frames"],
                    help="at most this many past frames behind each estimate (IEN training window); 0 = unbounded")
    ap.add_argument("--commit-frames", type=int, default=d["commit_frames"],
                    help="consecutive frames above th_target before committing or re-targeting")
    ap.add_argument("--max-episode-s", type=float, default=d["max_episode_s"])
    add_tracker_flags(ap)  # fresh reaches' eye tracker (sim.record's flags), checked with the others in validate
    ap.add_argument("--plan-clock", choices=PLAN_CLOCKS, default=d["plan_clock"],
                    help="planning on the simulated clock: charged (its planning work, the default), free (the paused "
                         "clock: planning takes no simulated time) or wall (its measured wall time; machine-dependent)")
    ap.add_argument("--serial-planning", action="store_true",
                    help="plan in this process only (default with the IEN: a second process plans the cups ahead; same plans)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--rerun", type=Path, default=None, metavar="FILE.rrd",
                    help="write the run as one Rerun recording (one timeline per episode; pip install -e '.[viz]'; "
                         "open it with: rerun FILE.rrd)")
    ap.add_argument("--mcap", type=Path, default=None, metavar="FILE.mcap",
                    help="write the run as one ROS 2 bag in MCAP storage (one topic namespace per episode; "
                         "pip install -e '.[ros]'; docs/episode-format.md lists the topics)")
    ap.add_argument("--lerobot", type=Path, default=None, metavar="DIR",
                    help="write the episodes as a LeRobot v3.0 dataset in DIR (15 fps of simulated time; an existing "
                         "dataset of this robot and feature set is appended to; pip install -e '.[lerobot]'; "
                         "docs/episode-format.md lists the features)")


def config_from_args(ns) -> PickupConfig:
    """The PickupConfig of parsed flags (a field with no flag in ``ns`` keeps its default)."""
    return PickupConfig.of(**{name: getattr(ns, name) for name in PickupConfig().settings() if hasattr(ns, name)})


def parse_args(argv: list[str] | None = None) -> PickupConfig:
    ap = OneLineArgumentParser(prog="python -m scenarios.pickup",
                        description="Tele-operated cup pickup: proactive (IEN) vs reactive, with the time saved.")
    d = PickupConfig()
    for m in MODES:
        ap.add_argument(f"--{m}", action="store_true", help=f"run the {m} mode")
    ap.add_argument("--compare", action="store_true", help="run the chosen modes (default all four) on the same trials")
    ap.add_argument("--no-baseline", action="store_true",
                    help="run the one chosen mode alone (by default reactive runs after it on the same trials, "
                         "for the time saved)")
    add_setting_flags(ap, d)
    ap.add_argument("--recordings", type=Path, default=None, help="a trial .npz or a folder of them")
    ap.add_argument("--user", default=d.source.user, help="simulated user for fresh reaches")
    ap.add_argument("--video", type=Path, default=None)
    ap.add_argument("--plot", type=Path, default=None)
    ap.add_argument("--gui", action="store_true", help="PyBullet GUI (only where a display exists)")
    return config_from_args(ap.parse_args(argv))


def _check_writable(path: Path | None, flag: str) -> None:
    """sim.cli's output check (PickupError, one line); then the file's folder is made, as its
    writers (the JSON, the plot, the video) expect it."""
    if path is None:
        return
    try:
        check_output_file(path, flag)
    except ValueError as exc:
        raise PickupError(str(exc)) from None
    path.parent.mkdir(parents=True, exist_ok=True)


def _check_state_folder(path: Path | None) -> None:
    """--save-adapt-state: checked before the run (the state is written after it)."""
    if path is None:
        return
    from intent.adapt import AdaptationError, check_state_folder

    try:
        check_state_folder(path)
    except AdaptationError as exc:
        raise PickupError(f"--save-adapt-state: {exc}") from None
    _check_writable(path / "adapter.json", "--save-adapt-state")  # (or motion_adapter.json: the same folder)


def save_adapt_state(models: Models, cfg: PickupConfig) -> None:
    """The proactive mode's operator state, every confirmed reach of the run learnt (Models.finish first)."""
    from intent.adapt import AdaptationError
    from intent.motion_adapt import MotionAdaptationError

    est = models.estimator_for("proactive")
    try:
        if cfg.estimator.adapt:  # motion / fusion: the motion model's operator parameters
            getattr(est, "motion", est).operator.save_state(cfg.estimator.save_adapt_state)
        else:
            est.adapter.save_state(cfg.estimator.save_adapt_state)
    except (AdaptationError, MotionAdaptationError, OSError) as exc:
        raise PickupError(f"--save-adapt-state {cfg.estimator.save_adapt_state}: {exc}") from None


def open_rerun(cfg: PickupConfig):
    """``--rerun``: the run's Rerun recording (scenarios.rerun_log), checked before any work; else None."""
    if cfg.outputs.rerun is None:
        return None
    from scenarios.rerun_log import RerunLog

    return RerunLog(cfg.outputs.rerun)


def check_bag(cfg: PickupConfig) -> None:
    """``--mcap``'s path and the ``rosbags`` package, checked before any work (nothing written)."""
    if cfg.outputs.mcap is not None:
        from scenarios.bag_log import check_path, require_rosbags

        check_path(cfg.outputs.mcap)
        require_rosbags()


def open_bag(cfg: PickupConfig):
    """``--mcap``: the run's ROS 2 bag (scenarios.bag_log); else None."""
    if cfg.outputs.mcap is None:
        return None
    from scenarios.bag_log import BagLog

    return BagLog(cfg.outputs.mcap)


def check_lerobot(cfg: PickupConfig) -> None:
    """``--lerobot``'s folder (writable; new, empty or a dataset of this robot, fps and feature set)
    and the writers' packages, checked before any work (nothing written)."""
    if cfg.outputs.lerobot is not None:
        from scenarios.lerobot_log import check_path, require_writers

        require_writers()
        check_path(cfg.outputs.lerobot)


def open_lerobot(cfg: PickupConfig):
    """``--lerobot``: the run's LeRobot dataset (scenarios.lerobot_log); else None."""
    if cfg.outputs.lerobot is None:
        return None
    from scenarios.lerobot_log import LerobotLog

    return LerobotLog(cfg.outputs.lerobot)


def close_outputs(ok: bool, rerun, bag, lerobot=None) -> None:
    """The run's recordings closed: kept when the run ended well, else dropped (nothing half-written);
    the bag's and the dataset's paths printed."""
    if rerun is not None:
        rerun.close(ok=ok)
    for out in (bag, lerobot):
        if out is not None:
            out.close(ok=ok)
            if ok:
                print(out.summary(), flush=True)


def run_trials(cfg: PickupConfig, models: Models, trials: list[dict], rerun=None, bag=None,
               lerobot=None) -> list[dict]:
    """Every mode on every trial, in order; each episode's line printed as it ends."""
    modes = cfg.modes()
    shown_mode = shown_mode_of(modes)
    recorders = [r for r in (rerun, bag, lerobot) if r is not None]  # each writes every episode
    episodes = []
    for i, trial in enumerate(trials):
        for mode in modes:
            # every episode's planner starts from the shipped via experience alone (a fresh
            # PickExecutor), so a trial's result does not depend on the order or on the others
            # (but for ien-adaptive's estimate: each mode's learns from its trials before)
            first = i == 0 and mode == shown_mode
            logged = (first and (cfg.outputs.plot or cfg.outputs.video)) or bool(recorders)
            log = EpisodeLog() if logged else None
            video = VideoWriter(cfg.outputs.video, trial, log=log, mode=mode, th_target=cfg.robot.th_target) \
                if first and cfg.outputs.video else None
            loggers = [r.episode(trial, i, mode, cfg.robot.th_target, log=log) for r in recorders]
            try:
                ep = run_episode(trial, i, mode, cfg, models, log=log, frame_callback=chain(video, *loggers))
            finally:
                if video is not None:
                    video.close()
            ep["th_target"] = cfg.robot.th_target
            for logger in loggers:
                logger.end(ep)
            episodes.append(ep)
            print(episode_line(ep), flush=True)
            if first and log is not None and cfg.outputs.plot:
                plot_episode(log, ep, cfg.outputs.plot)
    return episodes


def run(cfg: PickupConfig) -> dict:
    cfg.validate()
    for path, flag in ((cfg.outputs.json, "--json"), (cfg.outputs.video, "--video"), (cfg.outputs.plot, "--plot")):
        _check_writable(path, flag)
    _check_state_folder(cfg.estimator.save_adapt_state)
    check_bag(cfg)
    check_lerobot(cfg)
    rerun = open_rerun(cfg)
    bag = lerobot = None
    try:
        bag = open_bag(cfg)
        lerobot = open_lerobot(cfg)
        models = load_models(cfg)
        trials = load_trials(cfg)
        if lerobot is not None:  # the trials' image sizes against an existing dataset's, before any episode
            lerobot.bind_trials(trials)
        episodes = run_trials(cfg, models, trials, rerun, bag, lerobot)
    except BaseException:
        close_outputs(False, rerun, bag, lerobot)  # nothing half-written
        raise
    close_outputs(True, rerun, bag, lerobot)
    if models is not None:  # (None: the tests' stand-in models)
        models.finish()  # the sessions' last confirmed reaches learnt (ien-adaptive)
    if cfg.estimator.save_adapt_state is not None:
        save_adapt_state(models, cfg)
    summary = summary_of(episodes)  # with the per-block figures for a long or an adaptive run
    result = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.settings().items()},
              "modes": summary, "episodes": episodes}
    print()
    print(format_table(summary))
    blocks = format_blocks(summary)
    if blocks:
        print(f"\n{blocks}")
    if cfg.outputs.json is not None:
        cfg.outputs.json.write_text(json.dumps(result, indent=2, default=json_default))
    return result


def shown_mode_of(modes: list[str]) -> str:
    """The mode whose first episode ``--plot`` / ``--video`` show: proactive where it runs, else the
    last mode that is not the reactive baseline (reactive alone is shown when it runs alone)."""
    if "proactive" in modes:
        return "proactive"
    return ([m for m in modes if m != "reactive"] or modes)[-1]


def episode_line(ep: dict) -> str:
    """One printed line per episode (the README explains its fields); a limit violation or a
    collision is never silent: its count and first event follow on the same line."""
    status = "ok" if ep["success"] else f"FAILED ({ep['reason']})"
    commit = ""
    if ep["commit_s"] is not None:  # the oracle's commit is its message's arrival, on no hand frame
        commit = f" commit {ep['commit_s']:.2f} s" + (f" (frame {ep['commit_frame']})" if ep.get("commit_frame") else "")
    done = f"{ep['completion_s']:.2f} s" if ep["completion_s"] is not None else "-"
    grasp = f" grasp {ep['grasp_used']}" + (" (substituted)" if ep.get("grasp_substituted") else "") \
        if ep.get("grasp_used") else ""
    line = (f"trial {ep['trial']} {ep['mode']:<9} completion {done}{commit} wrong commits {ep['wrong_commits']} "
            f"re-targets {ep['retargets']}{grasp} wall {ep['wall_s']:.1f} s  {status}")
    safety = ep.get("safety") or {}
    if safety.get("limit_violations") or safety.get("collisions"):
        first = safety["events"][0] if safety.get("events") else ""
        line += (f"  SAFETY: {safety['limit_violations']} limit-violation ticks, {safety['collisions']} "
                 f"collision ticks ({first})")
    return line


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = parse_args(argv)
        one_thread_per_process()
        run(cfg)
    except PickupError as exc:
        sys.stderr.write(f"python -m scenarios.pickup: error: {exc}\n")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
