"""Live tele-operation: a person's hand (a depth camera, a webcam, or a recording at its own pace)
drives the simulated robot in real time, watched on a web page.

    python -m scenarios.live --source SPEC [--mode proactive|hedge|reactive] [every setting flag of
        scenarios.pickup] [--trials N] [--seed S] [--save DIR] [--port P] [--host H] [--json OUT]
        [--rerun FILE.rrd] [--mcap FILE.mcap] [--lerobot DIR] [--no-server] [--view-fps F]
        [--gaze FILE.csv [--gaze-format pupil|plain] [--gaze-offset-s S] [--gaze-min-confidence C]]

SPEC: ``realsense``, ``webcam[:N]``, or a recording ``FILE.npz`` / ``DIR`` (``scenarios.live_sources``).
Each trial is one episode of the chosen mode (``scenarios.live_episode``: the simulation's clock
follows the wall clock; the estimator steps on each frame as it arrives). A recording source runs
its trials one after another (``--trials N``: the first N by name) and the run then ends by itself;
a camera's trials start with the page's "next trial" button and end when the user's confirmed
cup is lifted (its "confirm cup k" buttons), until ``--trials N`` or Ctrl-C. The page is at
http://127.0.0.1:P (``--port``, default 8765; ``--host`` to listen elsewhere). ``--save DIR`` writes
each trial as a recording (``docs/recording-format.md``) that ``scenarios.pickup --recordings DIR``
replays; ``--json`` is ``scenarios.pickup``'s, each episode with its ``live`` figures (lag in camera
frames, frame-to-command latency); ``--rerun`` writes the run as one Rerun recording, ``--mcap`` as one ROS 2 bag (``scenarios.bag_log``),
``--lerobot DIR`` its episodes as a LeRobot v3.0 dataset (``scenarios.lerobot_log``; the image sizes are
fixed at the first trial). ``--gaze FILE.csv``: an eye tracker's stream (``sim.gaze_import``'s formats
and flags) played beside the hand frames by its own time stamps, to a gaze-reading estimator and to
the page, which draws the latest valid point on the HMD view (``scenarios.live_gaze``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

from scenarios.config import PickupConfig, PickupError
from scenarios.episode import scene_config_from_trial
from scenarios.jsonable import json_default
from scenarios.live_episode import LagMeter, LiveEpisode, run_paced
from scenarios.live_gaze import GazeFeed, GazeOptions, gaze_tracks, summary_line
from scenarios.live_render import RenderWorker
from scenarios.live_server import LiveHub, LiveServer, bind, require_web
from scenarios.live_sources import parse_source, recording_of
from scenarios.live_view import LiveView
from scenarios.media import EpisodeLog
from scenarios.pickup import (
    add_setting_flags,
    check_bag,
    check_lerobot,
    close_outputs,
    config_from_args,
    episode_line,
    load_models,
    open_bag,
    open_lerobot,
    open_rerun,
    save_adapt_state,
)
from scenarios.report import format_table, summary_of
from scenarios.rerun_log import chain
from sim.cli import (
    PORT,
    OneLineArgumentParser,
    Range,
    check_output_dir,
    check_ranges,
    fail,
    float_in,
    one_thread_per_process,
    positive_float,
)
from sim.gaze import TRACKER_SETTINGS
from sim.gaze_import import FORMATS

PROG = "python -m scenarios.live"
LIVE_MODES = ("proactive", "hedge", "reactive")
# --trials once parsed (None: every recording, or until stopped; scenarios.pickup's other settings:
# PickupConfig.validate, before any work)
LIVE_RANGES = {"--trials": Range(int, 1)}


@dataclass
class LiveOptions:
    """The flags of ``scenarios.live`` that ``PickupConfig`` has not."""

    source: str
    mode: str = "proactive"
    save: Path | None = None
    port: int = 8765
    host: str = "127.0.0.1"
    no_server: bool = False
    view_fps: float = 4.0
    trials: int | None = None  # None: every recording, or until stopped (a camera)
    wait_page: bool = False  # the first trial waits for a page to connect
    linger_s: float = 5.0  # the page stays up this long after the session's last trial
    gaze: GazeOptions | None = None  # --gaze FILE.csv and its flags (scenarios.live_gaze)


def parse_args(argv: list[str] | None = None) -> tuple[PickupConfig, LiveOptions]:
    ap = OneLineArgumentParser(prog=PROG, description="Live tele-operation of the simulated robot, on a web page.")
    ap.add_argument("--source", required=True, metavar="SPEC",
                    help="realsense, webcam[:N], or a recording FILE.npz / DIR played as if live")
    ap.add_argument("--mode", choices=LIVE_MODES, default="proactive")
    add_setting_flags(ap)  # scenarios.pickup's settings (--estimator, --latency-ms, --th-target, ...)
    ap.set_defaults(trials=None, plan_clock="wall")  # (live: planning costs the wall time it takes)
    ap.add_argument("--save", type=Path, default=None, metavar="DIR", help="write each trial as a recording here")
    # --port, --linger-s: the types' names are those tests/data/cli_reference.json records for them
    ap.add_argument("--port", type=PORT.argtype("non_negative_int"), default=8765,
                    help="the page's port (0: any free one)")
    ap.add_argument("--host", default="127.0.0.1", help="the address the page listens on (default loopback only)")
    ap.add_argument("--no-server", action="store_true", help="no page (a recording source runs headless)")
    ap.add_argument("--view-fps", type=positive_float, default=4.0,
                    help="the page's images per second of wall time (rendering costs the simulation's thread)")
    ap.add_argument("--wait-page", action="store_true", help="start the first trial once a page is connected")
    ap.add_argument("--linger-s", type=float_in(0.0, 86400.0, name="non_negative_float"), default=5.0,
                    help="keep the page up this long after the last trial (default 5 s, at most a day)")
    # the gaze stream: sim.import_frames' flags (sim.gaze_import reads the file)
    ap.add_argument("--gaze", type=Path, default=None, metavar="FILE.csv",
                    help="an eye tracker's export played beside the hand frames: Pupil gaze_positions.csv or "
                         "t_s,x_px,y_px,confidence (HMD pixels)")
    ap.add_argument("--gaze-format", choices=FORMATS, default=None,
                    help="the --gaze file's format (default: told from its header)")
    ap.add_argument("--gaze-offset-s", type=float_in(), default=None,
                    help="added to the gaze times to put them on the trial's clock (frame 0 at 0 s; default 0)")
    ap.add_argument("--gaze-min-confidence", type=float_in(0.0, 1.0), default=None,
                    help="samples below it are invalid (default 0.6 for pupil, 0 for plain)")
    ns = ap.parse_args(argv)
    check_ranges(ap, ns, LIVE_RANGES)
    gaze = None
    if ns.gaze is not None:
        gaze = GazeOptions(ns.gaze, ns.gaze_format, 0.0 if ns.gaze_offset_s is None else ns.gaze_offset_s,
                           ns.gaze_min_confidence)
    else:
        given = [f for f, v in (("--gaze-format", ns.gaze_format), ("--gaze-offset-s", ns.gaze_offset_s),
                                ("--gaze-min-confidence", ns.gaze_min_confidence)) if v is not None]
        if given:
            ap.error(f"{given[0]} needs --gaze FILE.csv")
    opts = LiveOptions(source=ns.source, mode=ns.mode, save=ns.save, port=ns.port, host=ns.host,
                       no_server=ns.no_server, view_fps=ns.view_fps, trials=ns.trials, wait_page=ns.wait_page,
                       linger_s=ns.linger_s, gaze=gaze)
    ns.trials = ns.trials or 1  # (PickupConfig's count: the live run counts its own)
    cfg = config_from_args(ns)
    setattr(cfg.choice, opts.mode, True)
    cfg.choice.no_baseline = True
    return cfg, opts


# ----------------------------------------------------------------------------- checks before any work
def check_outputs(cfg: PickupConfig, opts: LiveOptions) -> None:
    from sim.cli import check_output_file

    try:
        if cfg.outputs.json is not None:
            check_output_file(cfg.outputs.json, "--json")
        if opts.save is not None:
            check_output_dir(opts.save, "--save")
    except ValueError as exc:
        raise PickupError(str(exc)) from None
    check_bag(cfg)
    check_lerobot(cfg)


def check_modality(models, cfg: PickupConfig, source) -> None:
    """A colour-only camera needs an estimator that reads colour; a camera's trials have no target
    known in advance, so the estimators told the target cannot run on one."""
    if cfg.modes()[0] == "reactive":  # (reads no estimate)
        return
    est = models.estimator_for(cfg.modes()[0])
    modality = getattr(est, "modality", "depth")
    if source.kind == "camera" and modality == "depth" and "depth" not in source.camera.modalities:
        raise PickupError(f"--source {source.camera.name} gives colour only, and --estimator {cfg.estimator.name} reads "
                          "depth: give an RGB checkpoint (e.g. --checkpoint checkpoints/rgb-hand-ao)")
    if source.kind == "camera" and getattr(est, "needs_target", False):
        raise PickupError(f"--estimator {cfg.estimator.name} is told the target, which a live camera trial does not know")


# ----------------------------------------------------------------------------- one trial
def run_trial(i: int, trial: dict, source, cfg: PickupConfig, opts: LiveOptions, models, hub: LiveHub,
              rerun, base: dict, renderer=None, bag=None, lerobot=None) -> dict:
    mode = cfg.modes()[0]
    recorders = [r for r in (rerun, bag, lerobot) if r is not None]
    log = EpisodeLog() if recorders else None
    loggers = [r.episode(trial, i, mode, cfg.robot.th_target, log=log) for r in recorders]
    shown = loggers[0] if rerun is not None else None  # (Rerun also logs a camera's hand frames as they come)
    episode = LiveEpisode(trial, i, mode, cfg, models, target_known=source.has_reach_end, log=log,
                          frame_callback=chain(*loggers))
    fps = float(trial["fps"])
    meter = LagMeter(fps)
    try:
        hub.update(**base, status="preparing", trial=i, phase="idle", probs=None, events=[], can_confirm=False,
                   waiting_next=False, gaze=None)
        if renderer is not None:
            renderer.scene(scene_config_from_trial(trial), trial["scene_seed"])
        if episode.start():
            feed = source.feed(trial)
            if trial.get("gaze") is not None:  # (the eye tracker's stream beside the hand frames)
                feed = GazeFeed(feed, trial["gaze"])
            view = LiveView(hub, episode, trial, meter, opts.view_fps, {**base, "trial": i,
                            "can_confirm": not source.has_reach_end}, time.perf_counter, renderer)
            episode.on_estimate = view.estimate
            episode.on_plan = lambda text: hub.update(status=text)
            try:
                run_paced(episode, feed, meter, on_tick=lambda now, lag: _on_tick(now, lag, episode, feed, view,
                                                                                  hub, shown))
            finally:
                feed.close()
        ep = episode.finish()
        commits = episode.commit_report()
    finally:
        episode.close()
    ep["th_target"] = cfg.robot.th_target
    ep["live"] = {"source": opts.source, **meter.report(), "prepare_wall_s": round(episode.prepare_wall_s, 3),
                  "commits": commits}
    if episode.gaze is not None:
        ep["live"]["gaze"] = {"stream": str(opts.gaze.path) if opts.gaze is not None else "recording",
                              **episode.gaze.report()}
    for logger in loggers:
        logger.end(ep, trial)
    return ep


def _on_tick(now: float, lag: float, episode: LiveEpisode, feed, view: LiveView, hub: LiveHub, shown) -> None:
    command = hub.command()
    if command is not None and command[0] == "confirm" and not episode.target_known and not episode.confirm_sent:
        try:
            episode.set_target(int(command[1]))
            feed.confirm(now)
        except PickupError as exc:
            hub.update(message=str(exc))
    if shown is not None and not episode.target_known:
        shown.hand_frames(episode.trial)
    view(now, lag)


def save_trial_of(opts: LiveOptions, i: int, trial: dict, ep: dict, source) -> Path:
    from sim.recording import RecordingError, save_trial

    path = opts.save / f"trial_{i:05d}.npz"
    try:
        if source.kind == "camera":
            trial = recording_of({**trial, "confirmation_sent_s": ep.get("confirmation_sent_s", trial["t_s"][-1])})
        return save_trial(path, trial)
    except (RecordingError, OSError) as exc:
        raise PickupError(f"--save {path}: {exc}") from None


def completed_row(ep: dict) -> dict:
    live = ep["live"]["lag_frames"]
    commit = f"{ep['commit_s']:.2f} s (frame {ep['commit_frame']})" if ep.get("commit_s") is not None else "-"
    return {"trial": ep["trial"], "mode": ep["mode"], "completion_s": ep["completion_s"], "commit": commit,
            "lag": f"{live['median']:.2f} / {live['max']:.2f}", "result": "ok" if ep["success"] else ep["reason"][:60]}


# ----------------------------------------------------------------------------- the session
def wait_for_next(hub: LiveHub) -> None:
    """A camera's next trial starts with the page's button (Ctrl-C ends the session)."""
    hub.update(status="waiting for next trial", waiting_next=True)
    while True:
        command = hub.command()
        if command is not None and command[0] == "next":
            return
        time.sleep(0.05)


def run_session(cfg: PickupConfig, opts: LiveOptions, source, models, hub: LiveHub, rerun, renderer=None,
                bag=None, lerobot=None, camera_gaze=None) -> list[dict]:
    n = source.n_trials(opts.trials)
    mode = cfg.modes()[0]
    base = {"source": opts.source, "mode": mode, "th_target": cfg.robot.th_target}
    completed, episodes = [], []
    i = 0
    if opts.wait_page and not opts.no_server:
        hub.update(**base, status="waiting for a page")
        while not hub.watching():
            time.sleep(0.05)
    while n is None or i < n:
        if source.kind == "camera":
            wait_for_next(hub)
        trial = source.trial(i)
        if camera_gaze is not None:  # (--gaze with a camera: the stream from each trial's t = 0)
            trial["gaze"] = camera_gaze
        ep = run_trial(i, trial, source, cfg, opts, models, hub, rerun, base, renderer, bag, lerobot)
        episodes.append(ep)
        if opts.save is not None:
            save_trial_of(opts, i, trial, ep, source)
        completed.append(completed_row(ep))
        live = ep["live"]
        print(f"{episode_line(ep)}  lag median {live['lag_frames']['median']:.2f} max {live['lag_frames']['max']:.2f} "
              f"frames, frame-to-command median {live['frame_to_command_ms']['median']} ms", flush=True)
        hub.update(status="trial done", completed=completed, waiting_next=False)
        i += 1
    hub.update(status="session over", completed=completed, waiting_next=False)
    if not opts.no_server:
        time.sleep(opts.linger_s)  # (the page shows the last trial's result before the server goes)
    return episodes


def run(cfg: PickupConfig, opts: LiveOptions, ready=None, hub: LiveHub | None = None, source=None) -> dict:
    """The live session; ``ready(url)`` is called once the page serves (None: no page); ``hub``:
    the page's state (default a fresh one; a benchmark may mark it watched to pay for the images);
    ``source``: one made already (default: ``--source``'s)."""
    cfg.validate()
    given = [f"--{k.replace('_', '-')}" for k in TRACKER_SETTINGS if cfg.settings()[k] is not None]
    if given:  # (pickup's eye-tracker settings make fresh reaches' gaze; live plays a source's)
        raise PickupError(f"{' '.join(given)}: the tracker settings make fresh reaches' gaze; live plays the "
                          "--source's own gaze, or --gaze FILE")
    check_outputs(cfg, opts)
    if not opts.no_server:
        require_web()
    source = source or parse_source(opts.source, cfg.source.seed)
    server = rerun = bag = lerobot = renderer = camera_gaze = None
    ok = False
    try:
        if opts.gaze is not None:  # (the file checked against every trial before any work)
            tracks = gaze_tracks(opts.gaze, source)
            if isinstance(tracks, list):
                for trial, track in zip(source.trials, tracks):
                    trial["gaze"] = track  # (in place of a recording's own gaze)
            else:
                camera_gaze = tracks
            print(summary_line(opts.gaze, tracks), flush=True)
        sock = None if opts.no_server else bind(opts.host, opts.port)
        rerun = open_rerun(cfg)
        bag = open_bag(cfg)
        lerobot = open_lerobot(cfg)
        models = load_models(cfg)
        check_modality(models, cfg, source)
        hub = hub or LiveHub()
        if sock is not None:
            server = LiveServer(hub, sock)
            print(f"live page: {server.url}", flush=True)
        if server is not None or hub.watching():  # (the page's images, made in a second process)
            renderer = RenderWorker()
        if ready is not None:
            ready(server.url if server is not None else None)
        episodes = run_session(cfg, opts, source, models, hub, rerun, renderer, bag, lerobot, camera_gaze)
        ok = True
    finally:
        close_outputs(ok, rerun, bag, lerobot)
        if server is not None:
            server.stop()
        if renderer is not None:
            renderer.close()
        source.close()
    models.finish()  # (ien-adaptive: the last confirmed reach learnt)
    if cfg.estimator.save_adapt_state is not None:
        save_adapt_state(models, cfg)
    summary = summary_of(episodes)
    cfg.source.trials = len(episodes)  # (the trials the session ran)
    result = {"config": {k: (str(v) if isinstance(v, Path) else v) for k, v in cfg.settings().items()},
              "live": dataclasses.asdict(opts) | {"save": str(opts.save) if opts.save else None,
                                                  "gaze": gaze_settings(opts.gaze)},
              "modes": summary, "episodes": episodes}
    print()
    print(format_table(summary))
    if cfg.outputs.json is not None:
        cfg.outputs.json.write_text(json.dumps(result, indent=2, default=json_default))
    return result


def gaze_settings(gaze: GazeOptions | None) -> dict | None:
    if gaze is None:
        return None
    return {"file": str(gaze.path), "format": gaze.fmt, "offset_s": gaze.offset_s, "min_confidence": gaze.min_confidence}


def main(argv: list[str] | None = None) -> int:
    try:
        cfg, opts = parse_args(argv)
        one_thread_per_process()  # (the process's thread counts: the CLI's, as scenarios.pickup's)
        run(cfg, opts)
    except PickupError as exc:
        return fail(PROG, exc)
    except KeyboardInterrupt:
        return fail(PROG, "stopped (Ctrl-C)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
