"""``FrameSuccessClassifier``: the harness's own success judge, a small CNN on the third-person view.

Trained by the harness (``harness judge``, or ``harness run`` when a model without a progress output needs it) on
the ground-truth frames of the dataset's **train** split, labelled with the simulator's success flag of each frame
(``Episode.sim_success``), and conditioned on the instruction (``harness.judges.network``):

- **Sampling.** Successful frames are rare (an episode ends ``success_hold`` steps after the flag rises), so each
  batch is half successful and half unsuccessful frames; ``[judge] final_frame_share`` of it comes from the
  episodes' final frames (class-balanced among them), the frames an imagined rollout is judged on.
- **Budget.** ``steps`` updates or ``seconds`` of wall clock, whichever comes first; the learning rate decays on
  whichever binds (``harness.schedule``). Checkpoints every ``checkpoint_every`` updates, so a killed training
  resumes from the last one.
- **Calibration.** A temperature T (``p = sigmoid(logit / T)``) is fitted by log loss on the **val** split's
  frames, weighted as a training batch draws them: the 50/50 prior of balanced sampling stays (the prior of the
  final frames the suites judge, D_succ beside D_fail) and only over- or under-confidence is corrected. Without
  val episodes of both kinds T = 1, and ``calibration.json`` says it was not fitted.

Checkpoint directory ``harness.paths.checkpoint_dir(judge_model_key(cfg), profile, dataset recipe hash)``
(``success-judge``, with ``-goal-distance`` and ``-with-policies`` for the other kinds):
``judge.safetensors`` / ``judge.optim.safetensors`` / ``judge.json`` (``harness.checkpoints``: weights, AdamW
state, vocabulary, view, resolution, progress), ``train_config.json`` (the ``[judge]`` table it was trained
under), ``calibration.json`` (T and the val numbers), and ``complete.json`` written last, only when training
finished (``harness.training.COMPLETE``): a killed training is resumed, never mistaken for a finished one. A
checkpoint shipped in ``adapters/reference_checkpoints/<that key>/`` for the dataset is installed first
(``harness.reference_checkpoints.use_shipped``), as for the world models.

torch is imported where a network is built, so importing this module stays cheap.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from harness.config import JudgeConfig, Profile
from harness.data.reader import DatasetReader
from harness.errors import CheckpointError
from harness.judges import JudgeError, SuccessJudge
from harness.judges.evaluation import SplitFrames, binary_summary, fit_temperature, load_split_frames
from harness.training import config_changes

#: the checkpoint directory's model key: ``checkpoint_dir(JUDGE_MODEL, profile, recipe_hash)`` (the predicate
#: judge's is ``judge_model_key``'s, so both can be kept and compared)
JUDGE_MODEL = "success-judge"
#: the predicate judge regresses log(d / r), clipped to this many e-folds either side of the success radius: far
#: from the boundary only the sign matters
LOG_RATIO_CLIP = 3.0
WEIGHTS = "judge"  # the checkpoint stem (harness.checkpoints)
TRAIN_CONFIG = "train_config.json"
CALIBRATION = "calibration.json"
SUMMARY = "train_summary.json"
#: ``[judge]`` keys a resumed (or reused) training may differ in: budgets only; every other key shapes the weights
RESUMABLE_KEYS = frozenset({"steps", "seconds", "checkpoint_every", "threads"})
#: ``[judge]`` keys added after judges were trained and shipped, with the value such a judge was trained under
ADDED_KEYS = {"target": "success", "policy_episodes": 0}
LOGIT_BATCH = 256  # frames per forward pass at inference


@contextlib.contextmanager
def torch_threads(n: int):
    """torch's CPU thread count set to ``n`` inside the block, and restored after it (0: left as it is)."""
    import torch

    if n <= 0:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def judge_model_key(cfg: JudgeConfig) -> str:
    """The checkpoint key of the judge ``cfg`` trains: ``success-judge`` for the classifier of the dataset's frames,
    with the target appended for another (``success-judge-goal-distance``) and ``-with-policies`` when it also
    learns from the policies' rollouts, so that each kind keeps its own checkpoint and they can be compared."""
    return (JUDGE_MODEL + ("" if cfg.target == "success" else f"-{cfg.target}")
            + ("-with-policies" if cfg.policy_episodes else ""))


def judge_checkpoint_dir(profile: Profile, reader: DatasetReader) -> Path:
    from harness.paths import checkpoint_dir

    return checkpoint_dir(judge_model_key(profile.judge), profile.name, reader.recipe_hash)


def judge_name(target: str, view: str, policy_episodes: int = 0) -> str:
    """What tables call the judge: ``classifier (corner)``, or ``predicate (corner)`` for the goal-distance one;
    ``classifier (corner; policy rollouts)`` when it also learned from the policies' rollouts."""
    kind = "classifier" if target == "success" else "predicate"
    return f"{kind} ({view}{'; policy rollouts' if policy_episodes else ''})"


class FrameSuccessClassifier(SuccessJudge):
    """A trained success judge of one view (load it with ``FrameSuccessClassifier.load(directory)``): the
    classifier, or with ``target = "goal-distance"`` the predicate judge, whose network regresses log(d / r) and
    whose logit is its negation (so ``p >= 0.5`` is exactly the predicate ``d <= r`` on the distance it reads)."""

    kind = "frame-success-classifier"

    def __init__(self, net, vocabulary: list[str], view: str, resolution: int, temperature: float,
                 weights_sha256: str = "", directory: Path | None = None, threads: int = 0,
                 target: str = "success", policy_episodes: int = 0) -> None:
        self.net = net.eval()
        self.vocabulary = list(vocabulary)
        self._index = {s: i for i, s in enumerate(self.vocabulary)}
        self.view = view
        self.views = (view,)
        self.target = target
        if target != "success":
            self.kind = "frame-goal-distance-regressor"
        self.name = judge_name(target, view, policy_episodes)
        self.resolution = int(resolution)
        self.temperature = float(temperature)
        self.weights_sha256 = weights_sha256
        self.directory = directory
        self.threads = threads  # torch CPU threads while judging (JudgeConfig.threads)

    # ---- loading ---------------------------------------------------------------------------------------------
    @classmethod
    def load(cls, directory: str | Path, device: str = "cpu") -> "FrameSuccessClassifier":
        """The judge saved in ``directory`` (weights, vocabulary, view and temperature), on ``device``;
        ``CheckpointError`` naming the file when something is missing or does not fit."""
        from harness.checkpoints import load_checkpoint, read_meta
        from harness.data.shards import sha256_file

        directory = Path(directory)
        meta = read_meta(directory, WEIGHTS)
        for key in ("vocabulary", "view", "resolution", "config"):
            if key not in meta:
                raise CheckpointError(f"{directory / (WEIGHTS + '.json')}: missing key {key!r}; not a success-judge "
                                      "checkpoint")
        cfg = _config(meta["config"], directory / (WEIGHTS + ".json"))
        net = build_network(cfg, len(meta["vocabulary"]))
        load_checkpoint(directory, WEIGHTS, net)
        net.to(device)
        calibration = _read_json(directory / CALIBRATION)
        if not isinstance(calibration.get("temperature"), (int, float)) or calibration["temperature"] <= 0:
            raise CheckpointError(f"{directory / CALIBRATION}: expected a positive 'temperature', got "
                                  f"{calibration.get('temperature')!r}")
        return cls(net, meta["vocabulary"], meta["view"], meta["resolution"], calibration["temperature"],
                   sha256_file(directory / (WEIGHTS + ".safetensors")), directory, cfg.threads, cfg.target,
                   cfg.policy_episodes)

    # ---- judging ---------------------------------------------------------------------------------------------
    def instruction_ids(self, instructions: list[str]) -> np.ndarray:
        unknown = sorted({s for s in instructions if s not in self._index})
        if unknown:
            raise JudgeError(f"success judge {self.name}: unknown instruction(s) {unknown}; it was trained on the "
                             f"train split's instructions: {self.vocabulary} (train a judge on a dataset that has "
                             "these tasks)")
        return np.array([self._index[s] for s in instructions], dtype=np.int64)

    def logits(self, frames: np.ndarray, instructions: list[str]) -> np.ndarray:
        """Uncalibrated logits float64 ``(B,)`` of uint8 frames ``(B, H, W, 3)`` of the judge's view (the predicate
        judge's: −log(d / r) as it reads it, positive inside the success radius)."""
        return self.network_outputs(frames, instructions) * (1.0 if self.target == "success" else -1.0)

    def network_outputs(self, frames: np.ndarray, instructions: list[str]) -> np.ndarray:
        """The network's own outputs float64 ``(B,)``: the classifier's logits, the predicate judge's log(d / r)."""
        import torch

        if frames.shape[1:3] != (self.resolution, self.resolution):
            raise JudgeError(f"success judge {self.name}: frames of {frames.shape[1]}x{frames.shape[2]} px, expected "
                             f"{self.resolution}x{self.resolution} (the resolution of the dataset it was trained on)")
        ids = self.instruction_ids(instructions)
        device = next(self.net.parameters()).device
        out = []
        with torch.inference_mode(), torch_threads(self.threads):
            for i in range(0, len(frames), LOGIT_BATCH):
                x = torch.from_numpy(np.ascontiguousarray(frames[i:i + LOGIT_BATCH])).to(device)
                out.append(self.net(x, torch.from_numpy(ids[i:i + LOGIT_BATCH]).to(device)).float().cpu().numpy())
        return np.concatenate(out).astype(np.float64) if out else np.zeros(0)

    def predict(self, frames, instructions):
        z = self.logits(frames[self.view], instructions) / self.temperature
        return 1.0 / (1.0 + np.exp(-z))

    def identity(self) -> dict:
        return {**super().identity(), "view": self.view, "resolution": self.resolution,
                "temperature": self.temperature, "weights_sha256": self.weights_sha256}


def build_network(cfg: JudgeConfig, n_instructions: int):
    from harness.judges.network import FrameSuccessNet

    return FrameSuccessNet(n_instructions, tuple(cfg.channels), cfg.embedding_dim, cfg.hidden)


def _config(table: dict, where: Path) -> JudgeConfig:
    from harness.config import config_from_table
    from harness.errors import ConfigError

    try:
        return config_from_table(JudgeConfig, dict(table), str(where))
    except ConfigError as e:
        raise CheckpointError(f"{where}: the recorded [judge] config does not read ({e})") from None


def _read_json(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing; expected it in a success-judge checkpoint") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(doc, dict):
        raise CheckpointError(f"{path}: expected a JSON object")
    return doc


def check_recorded_config(cfg: JudgeConfig, directory: Path) -> None:
    """Refuse, by key, a checkpoint trained under other ``[judge]`` values than ``cfg`` (outside the budgets)."""
    path = Path(directory) / TRAIN_CONFIG
    recorded = {**ADDED_KEYS, **_read_json(path)}
    current = json.loads(json.dumps(cfg.to_json()))  # as JSON reads it back (tuples become lists)
    detail = config_changes(current, recorded, RESUMABLE_KEYS)
    if detail:
        raise CheckpointError(f"{directory}: this success judge was trained with other [judge] values ({detail}); "
                              "train it again under the new ones with `harness judge --restart` (same --profile)")


# ---- training -----------------------------------------------------------------------------------------------
class BalancedSampler:
    """Batches of frame indices, half successful and half not; ``final_share`` of each from episodes' final
    frames. A pool that is empty (no unsuccessful final frame, say) is replaced by all frames of that class."""

    def __init__(self, data: SplitFrames, final_share: float) -> None:
        y, last = data.success, data.final
        pos, neg = np.flatnonzero(y), np.flatnonzero(~y)
        final_pos, final_neg = np.flatnonzero(y & last), np.flatnonzero(~y & last)
        self.n = len(y)
        self.final_share = final_share
        self.pools = {"final_pos": final_pos if len(final_pos) else pos, "final_neg": final_neg if len(final_neg) else neg,
                      "pos": pos, "neg": neg}

    def sizes(self, batch: int) -> dict[str, int]:
        n_final = int(round(batch * self.final_share))
        rest = batch - n_final
        return {"final_pos": n_final // 2, "final_neg": n_final - n_final // 2, "pos": rest // 2,
                "neg": rest - rest // 2}

    def draw(self, rng: np.random.Generator, batch: int) -> np.ndarray:
        return np.concatenate([rng.choice(self.pools[k], size=n) for k, n in self.sizes(batch).items() if n > 0])

    def weights(self) -> np.ndarray:
        """Each frame's probability of being drawn into a batch (float64 ``(N,)``, summing to 1): the
        distribution the network learns under, which the temperature is fitted under too."""
        w = np.zeros(self.n)
        shares = {"final_pos": self.final_share / 2, "final_neg": self.final_share / 2,
                  "pos": (1 - self.final_share) / 2, "neg": (1 - self.final_share) / 2}
        for k, share in shares.items():
            if len(self.pools[k]):
                np.add.at(w, self.pools[k], share / len(self.pools[k]))
        return w / w.sum()


def random_shift(frames: np.ndarray, pixels: int, rng: np.random.Generator) -> np.ndarray:
    """Each frame translated by up to ``pixels`` in x and y (edges repeated): the judge should not hinge on the
    exact pixel an imagined frame puts an edge at."""
    if pixels == 0:
        return frames
    n, h, w, _ = frames.shape
    padded = np.pad(frames, ((0, 0), (pixels, pixels), (pixels, pixels), (0, 0)), mode="edge")
    dy, dx = rng.integers(0, 2 * pixels + 1, size=(2, n))
    return np.stack([padded[i, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(n)])


def _simulator(cfg: JudgeConfig, reader: DatasetReader):
    """The dataset's simulator, for the predicate judge's targets and the policies' rollouts (None when the judge
    needs neither); refused by name on a dataset without one."""
    if cfg.target == "success" and not cfg.policy_episodes:
        return None
    from harness.envs import make_env

    env = make_env(reader.config["env"], resolution=reader.resolution, views=reader.views)
    if not env.simulates:
        env.close()
        raise JudgeError(f"{reader.root}: the judge's goal distances and policy rollouts come from the simulator, and "
                         f"this dataset's platform {reader.config['env']!r} has none; use [judge] target = "
                         "\"success\" and policy_episodes = 0")
    return env


def judge_config_for(profile: Profile, reader: DatasetReader, say=None) -> JudgeConfig:
    """The profile's ``[judge]`` as it applies to this dataset: ``policy_episodes`` only where the learned policies
    can run (a platform with a simulator, every ``[policies]`` view in the dataset); elsewhere 0, so that a
    recorded dataset or another platform's gets the judge of its own frames (said when ``say`` is given)."""
    cfg = profile.judge
    if cfg.policy_episodes:
        from harness.envs import env_backend_class

        missing = sorted(set(profile.policies.views) - set(reader.views))
        if missing or not env_backend_class(reader.config["env"]).simulates:
            if say is not None:
                why = (f"the dataset has no {', '.join(map(repr, missing))} view for them" if missing
                       else f"platform {reader.config['env']!r} has no simulator")
                say(f"success judge: [judge] policy_episodes = {cfg.policy_episodes} does not apply here ({why}); "
                    "the judge learns from the dataset's frames alone")
            return dataclasses.replace(cfg, policy_episodes=0)
    return cfg


def _policy_dirs(profile: Profile, reader: DatasetReader, show_progress: bool = True, say=print) -> list[Path]:
    """The checkpoint folders of the profile's learned policies, when its judge learns from their rollouts
    (``[judge] policy_episodes``), every family trained first where it is not finished (as the policy suites do:
    a family killed mid-training is resumed, so the judge never learns from part of the family); else none."""
    if not profile.judge.policy_episodes:
        return []
    from harness.policies.learned import policy_root
    from harness.policies.training import family_policy_ids, train_policies

    root = policy_root(profile.name, reader.recipe_hash)
    train_policies(profile, reader, show_progress=show_progress, say=say)
    # the family the [policies] table defines, not every folder under the root (a dropped run's stay there)
    dirs = [root / p for p in family_policy_ids(profile.policies, root)]
    missing = [d.name for d in dirs if not d.is_dir()]
    if missing:
        raise CheckpointError(f"{root}: the learned policies {missing} of the [policies] family are missing after "
                              "their training; the judge learns from the whole family (`harness policies train`)")
    return dirs


def check_policy_family(profile: Profile, reader: DatasetReader, out: Path) -> None:
    """A finished judge that learned from policy rollouts must have learned from this profile's family: the policy
    ids it recorded against those the [policies] table defines (or, for a family whose training finished here,
    those it saved: a clock-bound one names its last update). Weights digests are not compared: the same family
    trained on another machine's kernels differs in its last bits, and the shipped judge is meant for it."""
    if not profile.judge.policy_episodes:
        return
    from harness.checkpoints import read_meta
    from harness.policies.learned import policy_root
    from harness.policies.training import family_policy_ids

    root = policy_root(profile.name, reader.recipe_hash)
    source = read_meta(out, WEIGHTS).get("policy_rollouts_source")
    recorded = sorted((source or {}).get("policies", {}))
    expected = sorted(family_policy_ids(profile.policies, root))
    if recorded != expected:
        what = ("records no policy rollouts" if source is None else
                f"learned from the rollouts of {', '.join(recorded) or 'no policy'} (without "
                f"{', '.join(sorted(set(expected) - set(recorded))) or 'none'} of the expected; with "
                f"{', '.join(sorted(set(recorded) - set(expected))) or 'none'} beyond them)")
        raise CheckpointError(f"{out}: this success judge {what}; expected the family {', '.join(expected)} "
                              f"(the profile's [policies] table, with the ids finished trainings saved in {root}); "
                              "train it again with `harness judge --restart`")


def policy_rollout_source(policy_dirs: list[Path], max_steps: int) -> dict:
    """What the policy rollouts a judge learns from depend on: each policy's weights digest and the horizon.
    Recorded in the judge's checkpoint, so that a resumed training refuses rollouts of other policies."""
    from harness.data.shards import sha256_file
    from harness.policies.learned import WEIGHTS as POLICY_WEIGHTS

    return {"policies": {d.name: sha256_file(d / f"{POLICY_WEIGHTS}.safetensors") for d in policy_dirs},
            "max_steps": int(max_steps)}


def train_success_judge(cfg: JudgeConfig, reader: DatasetReader, view: str, out: Path, resume: bool = True,
                        show_progress: bool = True, say=print, device: str = "cpu", policy_dirs=(),
                        policy_max_steps: int = 0) -> dict:
    """Train (or resume) the judge into ``out`` on ``device`` and fit its temperature; returns a summary. Does
    not write ``complete.json`` (``ensure_success_judge`` does, once this returns). With ``[judge]
    policy_episodes``, the policies in ``policy_dirs`` are rolled out for up to ``policy_max_steps`` steps."""
    with torch_threads(cfg.threads):
        return _train(cfg, reader, view, out, resume, show_progress, say, device, [Path(d) for d in policy_dirs],
                      policy_max_steps)


def _train(cfg: JudgeConfig, reader: DatasetReader, view: str, out: Path, resume: bool, show_progress: bool,
           say, device: str, policy_dirs: list[Path], policy_max_steps: int) -> dict:
    import torch
    from tqdm import tqdm

    from harness.checkpoints import exists, load_checkpoint, read_meta, save_checkpoint, write_json
    from harness.schedule import budget_fraction, warmup_cosine

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.time()
    resuming = resume and exists(out, WEIGHTS)
    source = policy_rollout_source(policy_dirs, policy_max_steps) if cfg.policy_episodes else None
    if resuming:
        check_recorded_config(cfg, out)
        recorded_source = read_meta(out, WEIGHTS).get("policy_rollouts_source")
        if recorded_source != source:
            raise CheckpointError(f"{out}: the unfinished judge learned from rollouts of other policies or another "
                                  f"horizon ({recorded_source} now {source}); train it again with `harness judge "
                                  "--restart`")
    else:
        write_json(out / TRAIN_CONFIG, cfg.to_json())
    from harness.data.reader import frame_stride

    train_refs = sorted(reader.episodes(split="train"), key=lambda r: r.episode_id)
    stride = frame_stride(reader, train_refs, 1)  # a bounded host memory at paper scale; final frames always kept
    if stride > 1:
        say(f"success judge: the train split's frames exceed the frame cache; keeping one frame in {stride} and "
            "every final frame")
    env = _simulator(cfg, reader)
    rollouts: dict = {}
    try:
        data = load_split_frames(reader, train_refs, view, stride, env=env if cfg.target != "success" else None,
                                 clip=LOG_RATIO_CLIP)
        if cfg.policy_episodes:
            from harness.judges.policy_frames import joined, policy_rollout_frames

            extra = policy_rollout_frames(reader, policy_dirs, cfg.policy_episodes, policy_max_steps,
                                          view, env, cfg.target != "success", LOG_RATIO_CLIP, say)
            say(f"success judge: {len(extra.success)} frames of {extra.episodes} policy rollouts added to the "
                f"{len(data.success)} dataset frames")
            rollouts = {"policies": list(source["policies"]), "episodes": extra.episodes,
                        "frames": int(len(extra.success)), "successful_episodes": int(extra.success[extra.final].sum())}
            data = joined(data, extra)
    finally:
        if env is not None:
            env.close()
    if not data.success.any() or data.success.all():
        which = "no successful" if not data.success.any() else "only successful"
        raise JudgeError(f"{reader.root}: the train split's {view!r} frames are {which} frames (simulator flag); "
                         "the success judge needs both kinds to learn from")
    vocabulary = sorted(set(data.instructions))
    index = {s: i for i, s in enumerate(vocabulary)}
    ids = np.array([index[s] for s in data.instructions], dtype=np.int64)
    load_seconds = time.time() - t_all

    torch.manual_seed(cfg.seed)
    net = build_network(cfg, len(vocabulary))
    net.to(device)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    step, seconds_before, losses = 0, 0.0, []
    if resuming:
        recorded = read_meta(out, WEIGHTS)
        if recorded.get("vocabulary") != vocabulary or recorded.get("view") != view:
            raise CheckpointError(f"{out}: the unfinished judge was trained on view {recorded.get('view')!r} with "
                                  f"instructions {recorded.get('vocabulary')}, not {view!r} with {vocabulary}; "
                                  "train it again with `harness judge --restart`")
        meta = load_checkpoint(out, WEIGHTS, net, opt)
        step, seconds_before, losses = int(meta["step"]), float(meta.get("seconds", 0.0)), list(meta.get("losses", []))
        say(f"success judge: resuming at update {step} ({seconds_before:.0f} s trained)")
    sampler = BalancedSampler(data, cfg.final_frame_share)
    rng = np.random.default_rng([cfg.seed, step])  # a resumed run draws on from where it stopped, reproducibly
    warmup = max(1, min(100, cfg.steps // 10))
    t0, stopped_by = time.time(), "steps"

    def meta() -> dict:
        return {"vocabulary": vocabulary, "view": view, "resolution": reader.resolution, "config": cfg.to_json(),
                "policy_rollouts_source": source,
                "recipe_hash": reader.recipe_hash, "seconds": seconds_before + time.time() - t0,
                "losses": losses[-200:]}

    bar = tqdm(total=cfg.steps, initial=step, desc="success judge", unit="update", disable=not show_progress)
    net.train()
    while step < cfg.steps:
        elapsed = seconds_before + time.time() - t0
        if elapsed > cfg.seconds:
            stopped_by = "seconds"
            break
        pick = sampler.draw(rng, cfg.batch_size)
        x = torch.from_numpy(random_shift(data.frames[pick], cfg.shift_pixels, rng)).to(device)
        for g in opt.param_groups:
            g["lr"] = warmup_cosine(cfg.lr, step, warmup, budget_fraction(step, cfg.steps, elapsed, cfg.seconds))
        out_ = net(x, torch.from_numpy(ids[pick]).to(device))
        if cfg.target == "success":
            y = torch.from_numpy(data.success[pick].astype(np.float32)).to(device)
            loss = torch.nn.functional.binary_cross_entropy_with_logits(out_, y)
        else:  # the predicate judge: the distance to the goal, in units of the success radius, on a log scale
            y = torch.from_numpy(data.goal_log_ratio[pick].astype(np.float32)).to(device)
            loss = torch.nn.functional.smooth_l1_loss(out_, y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        losses.append(round(float(loss.item()), 5))
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(losses[-50:]):.3f}")
        if step % cfg.checkpoint_every == 0:
            save_checkpoint(out, WEIGHTS, net, opt, meta(), step)
    bar.close()
    final = meta()
    save_checkpoint(out, WEIGHTS, net, opt, final, step)
    net.eval()

    # temperature on the val split, its frames weighted as a training batch draws them (class-balanced, final
    # frames at final_frame_share): the network's 50/50 prior is kept, which is the judging setting (final frames
    # of D_succ and D_fail), and only its over- or under-confidence is corrected
    judge = FrameSuccessClassifier(net, vocabulary, view, reader.resolution, 1.0, threads=cfg.threads,
                                   target=cfg.target, policy_episodes=cfg.policy_episodes)
    val_refs = sorted(reader.episodes(split="val"), key=lambda r: r.episode_id)
    calibration: dict = {"temperature": 1.0, "fitted_on": None, "val_episodes": len(val_refs)}
    val = load_split_frames(reader, val_refs, view) if val_refs else None
    if val is not None and val.success.any() and not val.success.all():
        z = judge.logits(val.frames, val.instructions)
        temperature = fit_temperature(z, val.success, BalancedSampler(val, cfg.final_frame_share).weights())
        sig = lambda t: 1.0 / (1.0 + np.exp(-z / t))  # noqa: E731
        calibration = {"temperature": round(temperature, 6),
                       "fitted_on": "val: log loss, frames weighted as a training batch draws them",
                       "val_episodes": len(val_refs),
                       "val_before": binary_summary(sig(1.0), val.success),
                       "val_after": binary_summary(sig(temperature), val.success),
                       "val_final_frames_after": binary_summary(sig(temperature)[val.final], val.success[val.final])}
    else:
        say(f"success judge: the val split of {reader.root} has no episodes with both successful and unsuccessful "
            "frames; temperature not fitted (T = 1)")
    write_json(out / CALIBRATION, calibration)
    summary = {"view": view, "resolution": reader.resolution, "instructions": len(vocabulary),
               "train_episodes": len(train_refs), "train_frames": int(len(data.success)),
               "train_successful_frames": int(data.success.sum()), "steps": step, "stopped_by": stopped_by,
               "train_seconds": round(final["seconds"], 1), "load_seconds": round(load_seconds, 1),
               "final_train_loss": float(np.mean(losses[-50:])) if losses else None,
               "parameters": int(sum(p.numel() for p in net.parameters())), "calibration": calibration,
               "policy_rollouts": rollouts or None, "total_seconds_this_call": round(time.time() - t_all, 1)}
    write_json(out / SUMMARY, summary)
    return summary


def ensure_success_judge(profile: Profile, reader: DatasetReader, view: str, show_progress: bool = True,
                         say=print, restart: bool = False, device: str = "cpu") -> FrameSuccessClassifier:
    """The success judge of (profile, dataset), on ``view``: the finished checkpoint in the cache, else the one
    shipped for this dataset, else trained now (saying so; resumed when a killed training left a checkpoint).
    ``restart`` discards an unfinished or finished checkpoint and trains from scratch."""
    from harness.checkpoints import write_json
    from harness.reference_checkpoints import use_shipped
    from harness.training import COMPLETE, is_trained

    profile = dataclasses.replace(profile, judge=judge_config_for(profile, reader, say))
    out = judge_checkpoint_dir(profile, reader)
    if restart and out.exists():
        import shutil

        shutil.rmtree(out)
    if not is_trained(out) and not restart:  # a fresh machine: the repository's own judge for this dataset, if any
        use_shipped(judge_model_key(profile.judge), profile.name, reader.recipe_hash, out, say)
    if not is_trained(out):
        say(f"success judge: no finished checkpoint for profile {profile.name} and dataset recipe {reader.recipe_hash}; "
            f"training one into {out} (at most {profile.judge.steps} updates or {profile.judge.seconds:.0f} s)")
        (out / COMPLETE).unlink(missing_ok=True)
        t0 = time.time()
        summary = train_success_judge(profile.judge, reader, view, out, resume=True, show_progress=show_progress,
                                      say=say, device=device,
                                      policy_dirs=_policy_dirs(profile, reader, show_progress, say),
                                      policy_max_steps=profile.policies.max_steps)
        write_json(out / COMPLETE, {"model": judge_model_key(profile.judge), "profile": profile.name,
                                    "recipe_hash": reader.recipe_hash,
                                    "seconds_this_call": round(time.time() - t0, 2), **summary})
        say(f"success judge: trained in {time.time() - t0:.0f} s ({summary['steps']} updates, stopped by "
            f"{summary['stopped_by']}; temperature {summary['calibration']['temperature']:.3g}): {out}")
    check_recorded_config(profile.judge, out)
    check_policy_family(profile, reader, out)
    judge = FrameSuccessClassifier.load(out, device)
    judge.threads = profile.judge.threads  # a runtime setting: this profile's, not the one it was trained under
    if judge.view != view:
        raise CheckpointError(f"{out}: this success judge reads view {judge.view!r}, not {view!r} (the dataset's "
                              "third-person view); train it again with `harness judge --restart`")
    return judge
