"""The ``harness`` command line.

Subcommands: ``run`` · ``report`` · ``train`` · ``judge`` · ``models`` · ``suites`` · ``data generate|verify|info``
· ``envs`` · ``doctor`` · ``lpips``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from harness.errors import HarnessError
from harness.paths import default_dataset_dir

EPILOG = """examples:
  harness run --suite controllability                     # Table 1 for every model, quick profile, Meta-World
  harness run --suite consistency --models oracle,copy-last --profile smoke --out runs/rt
  harness run --suite shuffle --require-pretrained-lpips  # fail instead of using a random AlexNet backbone
  harness report runs/controllability-metaworld-quick
  harness policies train --profile quick                  # the learned policies, then their real success
  harness run --suite policy-eval --models dworldeval,oracle,copy-last   # Fig. 6: rank them in imagination
  harness run --suite policy-replay --policies expert,noise-1.0,bc-cnn@2400 --executor ray --workers 2
  harness reproduce --profile quick                       # every paper table and figure, one report
  harness train --model dworldeval --profile quick
  harness judge --profile quick --out judge.json          # the success judge: trained when missing, then tested
  harness models
  harness suites
  harness data generate                                   # quick profile, default tasks, default cache dir
  harness data generate --profile smoke --out /tmp/smoke
  harness data generate --env metaworld --tasks pick-place-v3,push-v3 --episodes 20 --profile quick --out data/pp
  harness data verify data/pp
  harness envs metaworld
"""


def _csv(text: str | None):
    return None if text is None else tuple(t.strip() for t in text.split(",") if t.strip())


def cmd_data_generate(args) -> int:
    from harness.config import data_config_for, load_profile
    from harness.data.generate import generate_dataset

    profile = load_profile(args.profile, args.profile_file)
    cfg = data_config_for(profile, env=args.env, tasks=_csv(args.tasks), episodes_per_task=args.episodes,
                   resolution=args.resolution, views=_csv(args.views), workers=args.workers, seed=args.seed,
                   failure_share=args.failure_share)
    out = Path(args.out) if args.out else default_dataset_dir(cfg)
    print(f"dataset: {out}  (profile {profile.name}, {len(cfg.tasks)} tasks x {cfg.episodes_per_task} episodes, "
          f"{cfg.resolution}² {','.join(cfg.views)}, {cfg.workers} workers)", file=sys.stderr)
    m = generate_dataset(cfg, out, overwrite=args.overwrite, show_progress=not args.quiet, splits=_csv(args.splits))
    _print_summary(m, out)
    return 0


def cmd_data_import(args) -> int:
    from harness.data.lerobot import import_lerobot
    from harness.errors import ConfigError
    from harness.paths import default_cache

    src = Path(args.src)
    out = Path(args.out) if args.out else default_cache() / "datasets" / f"lerobot-{src.resolve().name}"
    cameras = None
    if args.cameras:
        cameras = {}
        for item in _csv(args.cameras):
            key, sep, view = item.partition("=")
            if not key:
                raise ConfigError(f"--cameras {item!r}: expected KEY or KEY=VIEW, e.g. "
                                  "observation.images.front=corner")
            cameras[key] = view if sep and view else key.rsplit(".", 1)[-1]
    import_lerobot(src, out, cameras=cameras, success_csv=args.success_csv, resolution=args.resolution,
                   action_kind=args.action_kind, overwrite=args.overwrite, show_progress=not args.quiet, say=_say)
    from harness.data.reader import DatasetReader

    m = DatasetReader(out, verify=True).manifest
    print(f"{out}: imported from {src} ({m['episodes']} episodes, recipe {m['recipe_hash']}, content "
          f"{m['content_hash']}); run the suites on it with --dataset {out}")
    return 0


def cmd_data_export(args) -> int:
    from harness.data.lerobot import export_lerobot

    export_lerobot(Path(args.dataset), Path(args.out), codec=args.codec, fps=args.fps, overwrite=args.overwrite,
                   say=_say)
    print(f"{args.out}: LeRobot v3.0 dataset of {args.dataset} ({args.codec})")
    return 0


def _print_summary(m: dict, out: Path) -> None:
    print(f"{out}: {m['episodes']} episodes, {m['steps']} steps, {m['bytes'] / 1e6:.1f} MB, recipe "
          f"{m['recipe_hash']}, content {m['content_hash']}; this call {m['generation_seconds_this_call']:.1f} s "
          f"({m['resumed_shards']} shards kept from an earlier run)")
    print("splits: " + ", ".join(f"{k} {len(v)}" for k, v in m["splits"].items())
          + f"; test: {len(m['test_success'])} successes (D_succ), {len(m['test_failure'])} failures (D_fail)")
    for task, pols in m["success_rates"].items():
        print(f"  {task:26s} " + "  ".join(f"{p} {d['success_rate']:.2f} (n={d['n']})" for p, d in pols.items()))


def cmd_data_verify(args) -> int:
    from harness.data.reader import DatasetReader

    r = DatasetReader(args.dir, verify=True)
    for ref in r.episodes():
        r.load_episode(ref)
    print(f"{args.dir}: OK — {len(r.episodes())} episodes, {len(r.manifest['shards'])} shards, checksums and "
          f"fields verified (recipe {r.recipe_hash}, content {r.content_hash})")
    return 0


def cmd_data_info(args) -> int:
    from harness.data.reader import DatasetReader

    r = DatasetReader(args.dir, verify=False)
    if args.json:
        m = {k: v for k, v in r.manifest.items() if k not in ("shards", "splits")}
        print(json.dumps(m, indent=1))
    else:
        _print_summary(r.manifest, Path(args.dir))
    return 0


def cmd_run(args) -> int:
    from harness.errors import ConfigError
    from harness.results import RunResult
    from harness.runner import run_over_platforms, run_suite
    from harness.suites import SUITES
    from reports import tables_for, tables_over_platforms, to_markdown

    suite = SUITES.get(args.suite)  # a typo fails here, with the registered names
    _check_device(args)
    envs = list(_csv(args.env) or ())
    common = dict(models=list(_csv(args.models)) if args.models else None, profile=_profile(args), out=args.out,
                  require_pretrained=args.require_pretrained_lpips, overwrite=args.overwrite,
                  show_progress=not args.quiet, say=_say, device=args.device)
    checkpoints = {}
    for item in args.checkpoint:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise ConfigError(f"--checkpoint {item!r}: expected MODEL=DIR, e.g. dworldeval=/path/to/checkpoint")
        checkpoints[name] = path
    if checkpoints:
        common["checkpoints"] = checkpoints
    if suite.platform_tables and not envs and args.dataset is None:
        from harness.envs import usable_platforms

        # a suite with a table over platforms (Table 4) runs over every platform present in this environment,
        # and the profile's own datasets on them
        envs = common["profile"].platform_datasets(usable_platforms())
        _say(f"{args.suite} over the platforms present: {', '.join(envs)} (choose with --env A,B)")
    from harness.suites.policy_eval import ClosedLoopSuite

    # every suite runs its jobs through the same executors (local: this process; ray: actors)
    common.update(executor=args.executor, address=args.address, workers=args.workers)
    if issubclass(suite, ClosedLoopSuite):
        from harness.policy_eval.runner import run_policy_suite

        if len(envs) > 1:
            raise ConfigError(f"suite {args.suite}: one platform at a time (--env {envs[0]})")
        run_dir = run_policy_suite(args.suite, env=envs[0] if envs else None, dataset=args.dataset,
                                   policies=list(_csv(args.policies)) if args.policies else None, **common)
        if not args.no_report:
            _build_report(run_dir)
        print(to_markdown(tables_for(RunResult.load(run_dir))[0]))
        return 0
    if args.policies:
        raise ConfigError(f"--policies: only the policy-evaluation suites take it "
                          f"({', '.join(n for n in SUITES.names() if issubclass(SUITES.get(n), ClosedLoopSuite))})")
    if len(envs) > 1:
        if args.dataset is not None:
            raise ConfigError("--dataset names one platform's dataset; it cannot be combined with several --env")
        run_dir = run_over_platforms(args.suite, envs, **common)
        if not args.no_report:
            _build_report(run_dir)
        from harness.results import platform_runs

        results = [RunResult.load(d) for d in platform_runs(run_dir)]
        print(to_markdown(tables_over_platforms(results)[0]))
        return 0
    run_dir = run_suite(args.suite, env=envs[0] if envs else None, dataset=args.dataset, **common)
    if not args.no_report:
        _build_report(run_dir)
    print(to_markdown(tables_for(RunResult.load(run_dir))[0]))  # the suite's main table, on stdout
    return 0


DEVICE_HELP = "where models train and imagine: auto (a CUDA GPU when torch sees one, else the CPU), cpu, cuda, cuda:N"


def _check_device(args) -> None:
    """A --device this machine does not have fails before anything is generated or trained."""
    from harness.compute import resolve_device

    resolve_device(args.device)


def _profile(args):
    from harness.config import load_profile

    return load_profile(args.profile, args.profile_file)


def _say(msg: str) -> None:
    print(f"harness: {msg}", file=sys.stderr)


def _build_report(run_dir: str | Path) -> Path:
    """A run directory's report after its run (the runners build none), each report.html said as it is written;
    a run over platforms (``platforms.json``): each platform's own report, then the one over all of them."""
    from harness.results import PLATFORMS, platform_runs
    from reports import build_report

    run_dir = Path(run_dir)
    if not (run_dir / PLATFORMS).exists():
        html = build_report(run_dir)
        _say(f"report: {html}")
        return html
    dirs = platform_runs(run_dir)
    for d in dirs:
        _say(f"report: {build_report(d)}")
    html = build_report(run_dir)
    _say(f"report over platforms {', '.join(d.name for d in dirs)}: {html}")
    return html


def cmd_report(args) -> int:
    from reports import build_report

    print(build_report(Path(args.run_dir)))
    return 0


def cmd_train(args) -> int:
    from harness.data.reader import DatasetReader
    from harness.models import ADAPTERS
    from harness.paths import checkpoint_dir
    from harness.runner import ensure_dataset, load_context
    from harness.training import train_model

    cls = ADAPTERS.get(args.model)
    _check_device(args)
    if not cls.trainable:
        raise HarnessError(f"world model {args.model!r} is not trainable (nothing to train)")
    prof = _profile(args)
    reader = DatasetReader(ensure_dataset(prof, args.env, args.dataset, not args.quiet, _say), verify=True)
    ctx = load_context(prof, reader, checkpoint_dir(args.model, prof.name, reader.recipe_hash), device=args.device)
    train_model(cls, ctx, resume=not args.restart, show_progress=not args.quiet, say=_say)
    return 0


def cmd_policies(args) -> int:
    from harness.data.reader import DatasetReader
    from harness.errors import ConfigError
    from harness.policies.learned import policy_root, read_policy_meta, trained_policy_ids
    from harness.runner import ensure_dataset

    prof = _profile(args)
    reader = DatasetReader(ensure_dataset(prof, args.env, args.dataset, not args.quiet, _say), verify=True)
    root = policy_root(prof.name, reader.recipe_hash)
    if args.action == "serve":
        from harness.policies.learned import load_policy
        from harness.policies.openpi import serve_policy

        if not args.policy:
            raise ConfigError("policies serve: name the policy to serve, e.g. `harness policies serve bc-cnn@4800`")
        if args.policy not in trained_policy_ids(root):
            raise ConfigError(f"policies serve {args.policy}: no such trained policy under {root} (trained: "
                              f"{', '.join(trained_policy_ids(root)) or 'none'})")
        try:
            serve_policy(load_policy(root / args.policy), args.host, args.port, say=_say)
        except KeyboardInterrupt:
            _say("stopped")
        return 0
    if args.policy:
        raise ConfigError(f"policies {args.action}: takes no policy id ({args.policy!r}); use --policies")
    if args.action == "train":
        from harness.policies.training import train_policies

        summary = train_policies(prof, reader, restart=args.restart, show_progress=not args.quiet, say=_say)
        for fam, s in summary.items():
            _say(f"{fam}: {', '.join(s['policies'])} ({s['updates']} updates, {s['train_seconds']:.0f} s, "
                 f"stopped by {s['stopped_by']}, final train loss {s['final_train_loss']:.4f})")
    if args.action == "list":
        ids = trained_policy_ids(root)
        print(f"learned policies for profile {prof.name}, dataset recipe {reader.recipe_hash} ({root}):")
        for pid in ids:
            meta = read_policy_meta(root / pid)
            print(f"  {pid:<22} {meta['architecture']:<12} views {','.join(meta['views'])}  "
                  f"{meta['demonstrations']} demonstrations, {meta['step']} updates")
        if not ids:
            print("  none (`harness policies train` trains them)")
        return 0
    # train and evaluate both end with every policy's real success on the evaluation episodes (cached)
    from harness.policy_eval.runner import real_success_table

    table = real_success_table(prof, reader, list(_csv(args.policies)) if args.policies else None,
                               show_progress=not args.quiet, say=_say)
    doc = {"profile": prof.name, "recipe_hash": reader.recipe_hash, "policies_config": prof.policies.to_json(),
           "real_success": table}
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
        _say(f"wrote {args.out}")
    print(f"{'policy':<22} real success [95% CI]   episodes  simulator s")
    for pid, row in table.items():
        print(f"{pid:<22} {row['real_success']:.3f} [{row['ci_low']:.3f}, {row['ci_high']:.3f}]   "
              f"{row['episodes']:>5}  {row['simulator_seconds']:>8.1f}")
    return 0


def cmd_plan(args) -> int:
    from harness.plan import plan, render, to_json

    prof = _profile(args)
    stages = plan(prof)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(to_json(prof, stages) + "\n")
        _say(f"wrote {args.out}")
    print(render(prof, stages))
    return 0


def cmd_reproduce(args) -> int:
    from harness.reproduce import reproduce
    from reports.combined import build_combined_report

    _check_device(args)
    html, ok = reproduce(_profile(args), envs=list(_csv(args.env)) if args.env else None, out=args.out,
                         steps=list(_csv(args.steps)) if args.steps else None,
                         models=list(_csv(args.models)) if args.models else None,
                         policies=list(_csv(args.policies)) if args.policies else None, executor=args.executor,
                         address=args.address, workers=args.workers,
                         require_pretrained=args.require_pretrained_lpips, show_progress=not args.quiet, say=_say,
                         device=args.device, build_report=_build_report, build_combined_report=build_combined_report)
    print(html)
    return 0 if ok else 1


def cmd_judge(args) -> int:
    import os
    import platform
    import time

    from harness.data.reader import DatasetReader
    from harness.compute import resolve_device
    from harness.judges.classifier import CALIBRATION, ensure_success_judge
    from harness.judges.evaluation import evaluate_judge
    from harness.runner import ensure_dataset, third_person_view
    from harness.training import COMPLETE

    prof = _profile(args)
    reader = DatasetReader(ensure_dataset(prof, args.env, args.dataset, not args.quiet, _say), verify=True)
    view = third_person_view(reader)
    t0 = time.time()
    judge = ensure_success_judge(prof, reader, view, show_progress=not args.quiet, say=_say, restart=args.restart,
                                 device=resolve_device(args.device))
    seconds = time.time() - t0
    _say(f"success judge {judge.name}: evaluating on the test split of {reader.root}")
    training = {k: v for k, v in json.loads((judge.directory / COMPLETE).read_text()).items() if k != "calibration"}
    report = {"judge": judge.identity(), "checkpoint": str(judge.directory), "profile": prof.name,
              "judge_config": prof.judge.to_json(),
              "dataset": {"path": str(reader.root), "recipe_hash": reader.recipe_hash, "env": reader.config["env"],
                          "resolution": reader.resolution, "view": view},
              "training": training, "seconds_to_train_or_load_this_call": round(seconds, 1),
              "calibration": json.loads((judge.directory / CALIBRATION).read_text()),
              "machine": {"system": platform.platform(), "cpus": os.cpu_count()},
              "test": evaluate_judge(judge, reader, "test", view)}
    text = json.dumps(report, indent=1) + "\n"
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
        _say(f"wrote {args.out}")
    print(text, end="")
    overall = report["test"]["overall"]
    for scope in ("all_frames", "final_frames"):
        m = overall[scope]
        if m.get("n"):
            _say(f"test {scope.replace('_', ' ')}: accuracy {m['accuracy']:.3f} (majority {m['majority_accuracy']:.3f}), "
                 f"Brier {m['brier']:.3f}, ECE {m['ece']:.3f}, n = {m['n']}")
    return 0


def cmd_models(args) -> int:
    from harness.models import ADAPTERS

    for name in ADAPTERS.names():
        cls = ADAPTERS.get(name)
        doc = (cls.__doc__ or sys.modules[cls.__module__].__doc__ or "").strip().splitlines()
        print(f"{name:16s} {'trainable' if cls.trainable else '         '}  [{ADAPTERS.origin(name)}] "
              f"{doc[0] if doc else ''}")
    return 0


def cmd_suites(args) -> int:
    from harness.suites import SUITES

    for name in SUITES.names():
        cls = SUITES.get(name)
        doc = (cls.__doc__ or sys.modules[cls.__module__].__doc__ or "").strip().splitlines()
        paper = ", ".join(cls.paper_tables) or "-"
        print(f"{name:16s} {paper:32s} [{SUITES.origin(name)}] {doc[0] if doc else ''}")
    return 0


def cmd_envs(args) -> int:
    from harness.envs import ENV_BACKENDS, make_env
    from harness.errors import PlatformUnavailable

    names = [args.env] if args.env else [n for n in ENV_BACKENDS if ENV_BACKENDS.get(n).simulates]
    for name in names:
        with make_env(name) as env:
            try:
                tasks = env.task_names()
            except PlatformUnavailable as e:
                if args.env:
                    raise
                print(f"{name}: not usable here ({e})")
                continue
            common = [v for v in env.view_names() if all(v in env.task_view_names(t) for t in tasks)]
            print(f"{name}: views {', '.join(common)}")
            for t in tasks:
                spec = env.task_spec(t)
                width = len(env.action_bounds(t)[0])  # A: the action width
                print(f"  {t:26s} {spec.max_steps:4d} steps  A={width:<2d} [{spec.family}] {spec.instruction}")
                extra = [v for v in env.task_view_names(t) if v not in common]
                if extra:
                    print(f"  {'':26s} + view {', '.join(extra)}")
    return 0


def cmd_lpips(args) -> int:
    import metrics

    net = metrics.lpips_net(require_pretrained=True)  # fetches and converts the trunk on first use
    print(json.dumps({"metric": net.name, **net.provenance}, indent=2))
    return 0


def cmd_doctor(args) -> int:
    from harness.doctor import main as doctor

    return doctor([args.env] if args.env else None)


def _add_data_args(group, several_envs: bool = False) -> None:
    group.add_argument("--profile", default="quick", metavar="NAME", help="smoke | quick | paper (default quick)")
    group.add_argument("--profile-file", metavar="TOML", help="a profile file of your own with the same tables")
    if several_envs:
        group.add_argument("--env", metavar="A,B", help="environment backend (default: the profile's, metaworld), "
                           "or a profile's dataset on one (maniskill-bimanual); the fidelity suite takes several, "
                           "comma-separated, and defaults to every platform present and the profile's datasets on "
                           "them (Table 4 over platforms)")
    else:
        group.add_argument("--env", metavar="NAME", help="environment backend (default: the profile's, metaworld), "
                           "or a profile's dataset on one (maniskill-bimanual)")
    group.add_argument("--dataset", metavar="DIR", help="use this dataset instead of the profile's (generated "
                       "into the cache when missing)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="harness", description="Benchmark harness for robot world models as "
                                "policy evaluators (dWorldEval protocols).", epilog=EPILOG,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    data = sub.add_parser("data", help="simulator ground-truth datasets")
    dsub = data.add_subparsers(dest="data_command", required=True)
    g = dsub.add_parser("generate", help="generate (or resume generating) a dataset", epilog=EPILOG,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    src = g.add_argument_group("what to generate (defaults from the profile)")
    src.add_argument("--profile", default="quick", metavar="NAME", help="smoke | quick | paper (default quick)")
    src.add_argument("--profile-file", metavar="TOML", help="a profile file of your own with the same tables")
    src.add_argument("--env", metavar="NAME", help="environment backend (default metaworld), or a profile's "
                     "dataset on one (maniskill-bimanual: its [platforms.<name>] table)")
    src.add_argument("--tasks", metavar="A,B", help="comma-separated task names")
    src.add_argument("--episodes", type=int, metavar="N", help="episodes per task")
    src.add_argument("--resolution", type=int, metavar="PX", help="square frame size")
    src.add_argument("--views", metavar="A,B", help="comma-separated camera views")
    src.add_argument("--failure-share", type=float, metavar="F", help="share of suboptimal-policy episodes")
    src.add_argument("--seed", type=int, metavar="S", help="base seed")
    run = g.add_argument_group("how")
    run.add_argument("--out", metavar="DIR", help="dataset directory (default: the cache, keyed by config)")
    run.add_argument("--workers", type=int, metavar="N", help="worker processes")
    run.add_argument("--overwrite", action="store_true", help="discard an existing dataset in --out")
    run.add_argument("--splits", metavar="A,B", help="generate only these splits (train, val, test; default all); "
                     "a later call adds the others and keeps what is there")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    g.set_defaults(func=cmd_data_generate)

    im = dsub.add_parser("import", help="import a local dataset of another format as a harness dataset (LeRobot "
                         "v3.0 / v2.1: docs/real_data.md)")
    im.add_argument("src", metavar="PATH", help="the dataset's directory (a local LeRobotDataset: meta/info.json ...)")
    im.add_argument("--format", required=True, choices=("lerobot",), help="its format")
    im.add_argument("--out", metavar="DIR", help="the harness dataset (default: the cache, lerobot-<name>)")
    im.add_argument("--cameras", metavar="KEY[=VIEW],...", help="the camera features to import and their view names "
                    "(default: every camera, named after its key's last part)")
    im.add_argument("--success-csv", metavar="FILE", help="episode_index,success per episode, for a dataset without a "
                    "success column")
    im.add_argument("--resolution", type=int, default=64, help="square frames of this side (center crop, area "
                    "resize; default 64, the quick profile's)")
    im.add_argument("--action-kind", default="delta", choices=("delta", "absolute"),
                    help="delta (end-effector or joint deltas: invertible by negation) or absolute positions")
    im.add_argument("--overwrite", action="store_true", help="replace an existing dataset in --out")
    im.add_argument("--quiet", action="store_true", help="no progress bar")
    im.set_defaults(func=cmd_data_import)
    ex = dsub.add_parser("export", help="write a harness dataset in another format (LeRobot v3.0)")
    ex.add_argument("dataset", metavar="DATASET", help="a harness dataset directory")
    ex.add_argument("--format", required=True, choices=("lerobot",), help="the format to write")
    ex.add_argument("--out", required=True, metavar="DIR", help="where to write it")
    ex.add_argument("--codec", default="h264", choices=("h264", "av1", "ffv1"),
                    help="the videos' codec: h264 (lossy, what LeRobot's tools read everywhere), av1, ffv1 (lossless)")
    ex.add_argument("--fps", type=int, help="frames per second (default: the source's, else 20)")
    ex.add_argument("--overwrite", action="store_true", help="replace an existing export in --out")
    ex.set_defaults(func=cmd_data_export)

    v = dsub.add_parser("verify", help="check checksums and every episode's fields")
    v.add_argument("dir", metavar="DIR")
    v.set_defaults(func=cmd_data_verify)
    i = dsub.add_parser("info", help="summary of a dataset's manifest")
    i.add_argument("dir", metavar="DIR")
    i.add_argument("--json", action="store_true")
    i.set_defaults(func=cmd_data_info)

    r = sub.add_parser("run", help="run a suite over world models and build its report", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    what = r.add_argument_group("what to run")
    what.add_argument("--suite", required=True, metavar="NAME",
                      help="a registered suite: built-in or from an installed package (`harness suites` lists them)")
    what.add_argument("--models", metavar="A,B", help="comma-separated world models (default: every registered "
                      "model that can run the suite; see `harness models`)")
    _add_data_args(what, several_envs=True)
    what.add_argument("--policies", metavar="A,B", help="policy-evaluation suites: the policies to rank (default: "
                      "every learned policy trained for the profile, see `harness policies list`; policy-replay also "
                      "takes state-based ones: expert, noise-<sigma>, random-<p>, stall, early-release)")
    how = r.add_argument_group("how")
    how.add_argument("--executor", default="local", choices=("local", "ray"),
                     help="where the rollouts run, for every suite (ray: one actor per worker, one per GPU where "
                     "the cluster has GPUs)")
    how.add_argument("--address", metavar="ADDR", help="with --executor ray: a running Ray cluster (default: start a "
                     "local one)")
    how.add_argument("--workers", type=int, metavar="N", help="with --executor ray: the number of actors (default: "
                     "the cluster's CPUs, or its GPUs when it has any)")
    how.add_argument("--out", metavar="DIR", help="run directory (default runs/<suite>-<env>-<profile>); an "
                     "existing one is resumed")
    how.add_argument("--checkpoint", action="append", default=[], metavar="MODEL=DIR",
                     help="score this checkpoint directory of a trainable model instead of the profile's own "
                     "(repeatable; it is loaded as it is, never trained)")
    how.add_argument("--device", default="auto", metavar="DEV", help=DEVICE_HELP)
    how.add_argument("--require-pretrained-lpips", action="store_true",
                     help="fail instead of falling back to a random AlexNet backbone (lpips[alex-random])")
    how.add_argument("--overwrite", action="store_true", help="discard an existing run directory")
    how.add_argument("--no-report", action="store_true", help="skip building the report at the end")
    how.add_argument("--quiet", action="store_true", help="no progress bars")
    r.set_defaults(func=cmd_run)

    rep = sub.add_parser("report", help="tables (md, LaTeX, CSV), plots and report.html of a run directory")
    rep.add_argument("run_dir", metavar="RUN_DIR")
    rep.set_defaults(func=cmd_report)

    t = sub.add_parser("train", help="train (or resume training) a trainable world model")
    t.add_argument("--model", required=True, metavar="NAME")
    _add_data_args(t)
    t.add_argument("--restart", action="store_true", help="ignore an unfinished checkpoint")
    t.add_argument("--device", default="auto", metavar="DEV", help=DEVICE_HELP)
    t.add_argument("--quiet", action="store_true", help="no progress bars")
    t.set_defaults(func=cmd_train)

    pl = sub.add_parser("plan", help="what each training stage of a profile needs: parameters, GPU memory (training "
                        "state + activations, measured on the meta device), host memory, wall-clock caps")
    pl.add_argument("--profile", default="quick", metavar="NAME", help="smoke | quick | paper (default quick)")
    pl.add_argument("--profile-file", metavar="TOML", help="a profile file of your own with the same tables")
    pl.add_argument("--out", metavar="FILE", help="also write the plan as JSON")
    pl.set_defaults(func=cmd_plan)

    from harness.reproduce import STEP_NAMES

    rp = sub.add_parser("reproduce", help="every suite and platform of the paper's tables and figures (Tables 1, 2, "
                        "4, 5, 6; Figs. 5, 6; the corruption figure), resumably, and one report")
    rp.add_argument("--profile", default="quick", metavar="NAME", help="smoke | quick | paper (default quick)")
    rp.add_argument("--profile-file", metavar="TOML", help="a profile file of your own with the same tables")
    rp.add_argument("--env", metavar="A,B", help="the platforms of Table 4 (default: every platform present and the "
                    "profile's datasets on them); the other steps run on the profile's platform")
    rp.add_argument("--steps", metavar="A,B", help=f"some of the steps only: {', '.join(STEP_NAMES)}")
    rp.add_argument("--models", metavar="A,B", help="the world models of every step (default: every registered model "
                    "that can run it)")
    rp.add_argument("--policies", metavar="A,B", help="the policies the policy steps rank (default: the profile's "
                    "learned policies, trained when missing)")
    rp.add_argument("--out", metavar="DIR", help="default runs/reproduce-<profile>; an existing one is resumed")
    rp.add_argument("--executor", default="local", choices=("local", "ray"), help="where every step's rollouts run")
    rp.add_argument("--address", metavar="ADDR", help="with --executor ray: a running Ray cluster")
    rp.add_argument("--workers", type=int, metavar="N", help="with --executor ray: the number of actors")
    rp.add_argument("--device", default="auto", metavar="DEV", help=DEVICE_HELP)
    rp.add_argument("--require-pretrained-lpips", action="store_true",
                    help="fail instead of falling back to a random AlexNet backbone (lpips[alex-random])")
    rp.add_argument("--quiet", action="store_true", help="no progress bars")
    rp.set_defaults(func=cmd_reproduce)

    pol = sub.add_parser("policies", help="the learned image-based policies that the policy-evaluation suites rank")
    pol.add_argument("action", choices=("train", "evaluate", "list", "serve"),
                     help="train: train the family (resumable) and run each policy in the simulator; evaluate: "
                     "real success of each policy on the evaluation episodes (cached); list: the trained policies; "
                     "serve: serve one over openpi's websocket protocol (policy id openpi:HOST:PORT elsewhere)")
    pol.add_argument("policy", nargs="?", metavar="ID", help="serve: the learned policy to serve, e.g. bc-cnn@4800")
    pol.add_argument("--host", default="127.0.0.1", help="serve: the address to listen on (default 127.0.0.1)")
    pol.add_argument("--port", type=int, default=8000, help="serve: the port (default 8000; 0: any free port)")
    _add_data_args(pol)
    pol.add_argument("--policies", metavar="A,B", help="evaluate: these policies only (learned ids or state-based "
                     "specs such as expert, noise-1.0)")
    pol.add_argument("--restart", action="store_true", help="train: discard the trained policies and train again")
    pol.add_argument("--out", metavar="FILE", help="write the real success table as JSON")
    pol.add_argument("--quiet", action="store_true", help="no progress bars")
    pol.set_defaults(func=cmd_policies)

    j = sub.add_parser("judge", help="the success judge of models without a progress output: train it when missing, "
                       "then print its held-out accuracy and calibration per task (JSON)")
    _add_data_args(j)
    j.add_argument("--out", metavar="FILE", help="also write the JSON to FILE")
    j.add_argument("--restart", action="store_true", help="discard its checkpoint (finished or not) and train anew")
    j.add_argument("--device", default="auto", metavar="DEV", help=DEVICE_HELP)
    j.add_argument("--quiet", action="store_true", help="no progress bars")
    j.set_defaults(func=cmd_judge)

    m = sub.add_parser("models", help="list registered world models (built-ins and entry points)")
    m.set_defaults(func=cmd_models)

    s = sub.add_parser("suites", help="list registered suites (built-ins and entry points) and the paper tables "
                       "they regenerate")
    s.set_defaults(func=cmd_suites)

    e = sub.add_parser("envs", help="list environment backends, their tasks and views")
    e.add_argument("env", nargs="?", metavar="ENV")
    e.set_defaults(func=cmd_envs)

    lp = sub.add_parser("lpips", help="fetch (once) and check the pretrained LPIPS AlexNet trunk; print where it "
                        "came from and its reference distances")
    lp.set_defaults(func=cmd_lpips)
    d = sub.add_parser("doctor", help="which platforms, metric backbone and accelerator work in this environment, "
                       "and how to enable the rest")
    d.add_argument("env", nargs="?", metavar="ENV", help="check one platform only")
    d.set_defaults(func=cmd_doctor)
    return p


def _user_errors() -> tuple[type[Exception], ...]:
    """The errors that are the user's to fix (printed without a traceback). The metrics library has its own
    (it does not depend on the harness); it can only have raised one if it was imported, and importing it here
    would load torch for every ``harness --help``."""
    lpips_model = sys.modules.get("metrics.lpips_model")
    return (HarnessError,) + ((lpips_model.LpipsUnavailableError,) if lpips_model is not None else ())


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except Exception as e:
        if not isinstance(e, _user_errors()):
            raise
        print(f"harness: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("harness: interrupted; finished work (dataset shards, rollout records, checkpoints) is kept — run "
              "the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
