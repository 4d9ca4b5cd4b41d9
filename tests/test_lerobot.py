"""LeRobot datasets in and out (harness/data/lerobot/): importing v3.0 and v2.1 layouts written here with
pyarrow and PyAV (no lerobot package, no hub, no network), exporting a harness dataset and importing it back, and
the errors that name bad input."""

import io
import json
import shutil
from fractions import Fraction

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

av = pytest.importorskip("av")

from harness.data.identity import content_hash, episode_digests  # noqa: E402
from harness.data.lerobot import export_lerobot, import_lerobot  # noqa: E402
from harness.data.reader import DatasetReader  # noqa: E402
from harness.errors import ConfigError, DatasetError  # noqa: E402

FPS = 10
RES = 32
TASKS = ["Pick up the red cube", "open the drawer"]
#: LeRobot camera key -> (height, width): one wider than tall (center crop), one square and not a multiple of RES
V3_CAMERAS = {"observation.images.front": (64, 96), "observation.images.wrist": (48, 48)}
#: episode index -> (rows, task index, next.success per row)
V3_EPISODES = {
    0: (12, 0, [False] * 10 + [True] * 2),
    1: (15, 1, [False] * 15),
    2: (10, 0, [False] * 9 + [True]),
    3: (14, 1, [False] * 14),
}
#: H.264 (yuv420p, CRF 18) on these smooth frames, after the area resize: per-frame mean and max absolute error
#: (measured: at most 1.5 and 5; the neighbouring frame is off by 5 on average, so a wrong frame fails the mean)
SYNTHETIC_MEAN_TOL, SYNTHETIC_MAX_TOL = 2.5, 12
#: H.264 export (yuv420p, CRF 18) of the smoke dataset's 32x32 Meta-World renders, absolute error in levels of
#: 255. Luma (what the codec keeps at full resolution): per-frame mean at most 3.1, 99th percentile 10.8 (measured).
#: RGB: per-frame mean up to 12.4 on the colourful gripper view -- the 4:2:0 chroma, at 16x16, blurs the colour
#: edges of so small a render (even CRF 0 leaves a mean of 4.4 and single pixels off by 190, so no bound on the
#: maximum is meaningful). ffv1 is the codec for an exact round trip.
ROUND_TRIP_LUMA_MEAN_TOL, ROUND_TRIP_LUMA_P99_TOL, ROUND_TRIP_RGB_MEAN_TOL = 5.0, 16.0, 16.0
LUMA = np.array([0.299, 0.587, 0.114])


def _frame(ep: int, t: int, cam: int, h: int, w: int) -> np.ndarray:
    """Smooth synthetic frame (H.264 keeps it well); each step adds 9 to every pixel so frames are told apart."""
    yy, xx = np.mgrid[0:h, 0:w]
    base = 40 + 9 * t + 5 * ep
    img = np.stack([base + 20 * cam + xx * 30 // w, base // 2 + yy * 40 // h,
                    np.full((h, w), 200 - base // 2 + 10 * cam)], axis=-1)
    return np.clip(img, 0, 255).astype(np.uint8)


def _expected(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    s = min(h, w)
    crop = img[(h - s) // 2:(h - s) // 2 + s, (w - s) // 2:(w - s) // 2 + s]
    return cv2.resize(crop, (RES, RES), interpolation=cv2.INTER_AREA)


def _actions(ep: int, n: int) -> np.ndarray:
    t = np.arange(n, dtype=np.float32)
    return np.stack([np.full(n, ep, np.float32), t, 0.5 * t, (t % 2) * 2 - 1], axis=1)


def _states(ep: int, n: int, width: int = 6) -> np.ndarray:
    return (ep * 10 + np.arange(n)[:, None] + np.arange(width)[None] * 0.1).astype(np.float32)


def _encode(path, episodes_frames, fps=FPS) -> list[tuple[float, float]]:
    """Encode episodes one after the other into one H.264 mp4; return each one's (from, to) timestamps."""
    path.parent.mkdir(parents=True, exist_ok=True)
    spans, k = [], 0
    with av.open(str(path), "w") as c:
        h, w = episodes_frames[0][0].shape[:2]
        s = c.add_stream("libx264", rate=fps, options={"crf": "18", "g": "2"})
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for frames in episodes_frames:
            start = k
            for img in frames:
                f = av.VideoFrame.from_ndarray(img, format="rgb24")
                f.pts, f.time_base = k, Fraction(1, fps)
                for p in s.encode(f):
                    c.mux(p)
                k += 1
            spans.append((start / fps, k / fps))
        for p in s.encode():
            c.mux(p)
    return spans


def _scalar(dtype):
    return {"dtype": dtype, "shape": [1], "names": None}


def _data_table(ep: int, n: int, task: int, first_index: int, extra=None) -> dict:
    cols = {
        "action": pa.array(_actions(ep, n).tolist(), type=pa.list_(pa.float32())),
        "observation.state": pa.array(_states(ep, n).tolist(), type=pa.list_(pa.float32())),
        "timestamp": pa.array(np.arange(n, dtype=np.float32) / FPS, type=pa.float32()),
        "frame_index": pa.array(np.arange(n), type=pa.int64()),
        "episode_index": pa.array(np.full(n, ep), type=pa.int64()),
        "index": pa.array(np.arange(first_index, first_index + n), type=pa.int64()),
        "task_index": pa.array(np.full(n, task), type=pa.int64()),
    }
    cols.update(extra or {})
    return cols


def write_v3(root, episodes=V3_EPISODES, cameras=V3_CAMERAS):
    """A LeRobot v3.0 dataset as LeRobot lays it out: two data files of two episodes each; the front camera's
    episodes in one video file, the wrist camera's split over two (so from_timestamp restarts at 0)."""
    features = {k: {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
                    "info": {"video.fps": FPS, "video.codec": "h264", "video.pix_fmt": "yuv420p"}}
                for k, (h, w) in cameras.items()}
    features.update({"action": {"dtype": "float32", "shape": [4], "names": None},
                     "observation.state": {"dtype": "float32", "shape": [6], "names": None},
                     "next.success": _scalar("bool"), "timestamp": _scalar("float32"),
                     "frame_index": _scalar("int64"), "episode_index": _scalar("int64"), "index": _scalar("int64"),
                     "task_index": _scalar("int64")})
    info = {"codebase_version": "v3.0", "robot_type": "so100", "fps": FPS, "total_episodes": len(episodes),
            "total_frames": sum(n for n, _, _ in episodes.values()), "total_tasks": len(TASKS), "chunks_size": 1000,
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 200,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "splits": {"train": f"0:{len(episodes)}"}, "features": features}
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    pd.DataFrame({"task_index": range(len(TASKS))}, index=pd.Index(TASKS, name="task")).to_parquet(
        root / "meta/tasks.parquet")
    eps = sorted(episodes)
    data_file = {e: k * 2 // len(eps) for k, e in enumerate(eps)}  # first half in file 0, the rest in file 1
    rows, first = {}, 0
    for e in eps:
        n, task, success = episodes[e]
        rows[e] = (first, first + n)
        first += n
    for f in sorted(set(data_file.values())):
        tables = [pa.table(_data_table(e, episodes[e][0], episodes[e][1], rows[e][0],
                                       {"next.success": pa.array(episodes[e][2], type=pa.bool_())}))
                  for e in eps if data_file[e] == f]
        path = root / f"data/chunk-000/file-{f:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables), path)
    meta = {e: {"episode_index": e, "tasks": [TASKS[episodes[e][1]]], "length": episodes[e][0],
                "data/chunk_index": 0, "data/file_index": data_file[e], "dataset_from_index": rows[e][0],
                "dataset_to_index": rows[e][1], "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                "stats/action/mean": [0.0] * 4} for e in eps}
    for cam_i, (key, (h, w)) in enumerate(cameras.items()):
        groups = [eps] if cam_i == 0 else [eps[:-1], eps[-1:]]
        for file_index, group in enumerate(groups):
            spans = _encode(root / f"videos/{key}/chunk-000/file-{file_index:03d}.mp4",
                            [[_frame(e, t, cam_i, h, w) for t in range(episodes[e][0])] for e in group])
            for e, (start, stop) in zip(group, spans):
                meta[e].update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": file_index,
                                f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": stop})
    path = root / "meta/episodes/chunk-000/file-000.parquet"
    path.parent.mkdir(parents=True)
    pd.DataFrame([meta[e] for e in eps]).to_parquet(path)
    return root


#: v2.1: episode index -> (rows, task index, action width); one video camera and one PNG image feature
V2_EPISODES = {0: (11, 1, 4), 1: (9, 0, 4), 2: (13, 0, 4)}
V2_VIDEO, V2_IMAGE = ("observation.images.top", (64, 64)), ("observation.image", (40, 56))


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def write_v21(root, episodes=V2_EPISODES):
    (vkey, (vh, vw)), (ikey, (ih, iw)) = V2_VIDEO, V2_IMAGE
    features = {vkey: {"dtype": "video", "shape": [vh, vw, 3], "names": ["height", "width", "channels"]},
                ikey: {"dtype": "image", "shape": [ih, iw, 3], "names": ["height", "width", "channels"]},
                "action": {"dtype": "float32", "shape": [4], "names": None},
                "observation.state": {"dtype": "float32", "shape": [6], "names": None},
                "timestamp": _scalar("float32"), "frame_index": _scalar("int64"),
                "episode_index": _scalar("int64"), "index": _scalar("int64"), "task_index": _scalar("int64")}
    info = {"codebase_version": "v2.1", "robot_type": "koch", "fps": FPS, "total_episodes": len(episodes),
            "total_frames": sum(v[0] for v in episodes.values()), "total_tasks": len(TASKS),
            "total_videos": len(episodes), "total_chunks": 1, "chunks_size": 1000,
            "data_path": "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            "video_path": "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
            "splits": {"train": f"0:{len(episodes)}"}, "features": features}
    (root / "meta").mkdir(parents=True)
    (root / "meta/info.json").write_text(json.dumps(info, indent=2))
    (root / "meta/tasks.jsonl").write_text(
        "".join(json.dumps({"task_index": i, "task": t}) + "\n" for i, t in enumerate(TASKS)))
    (root / "meta/episodes.jsonl").write_text("".join(
        json.dumps({"episode_index": e, "tasks": [TASKS[task]], "length": n}) + "\n"
        for e, (n, task, _) in sorted(episodes.items())))
    first = 0
    for e, (n, task, width) in sorted(episodes.items()):
        images = pa.array([{"bytes": _png(_frame(e, t, 1, ih, iw)), "path": f"frame_{t:06d}.png"} for t in range(n)],
                          type=pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
        cols = _data_table(e, n, task, first, {ikey: images})
        cols["action"] = pa.array(np.tile(_actions(e, n), (1, 2))[:, :width].tolist(), type=pa.list_(pa.float32()))
        path = root / f"data/chunk-000/episode_{e:06d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)
        _encode(root / f"videos/chunk-000/{vkey}/episode_{e:06d}.mp4", [[_frame(e, t, 0, vh, vw) for t in range(n)]])
        first += n
    return root


@pytest.fixture(scope="module")
def v3_source(tmp_path_factory):
    return write_v3(tmp_path_factory.mktemp("lerobot_v3") / "so100_pick")


@pytest.fixture(scope="module")
def v3_imported(v3_source, tmp_path_factory):
    out = tmp_path_factory.mktemp("imported_v3")
    import_lerobot(v3_source, out, resolution=RES, say=lambda *a: None)
    return out


def _frame_errors(got: np.ndarray, want: np.ndarray, percentile: float = 100) -> tuple[np.ndarray, float]:
    """Per-frame mean absolute error, and a percentile (default: the maximum) of all the absolute errors."""
    assert got.shape == want.shape
    diff = np.abs(got.astype(float) - want.astype(float))
    return diff.reshape(len(diff), -1).mean(1), float(np.percentile(diff, percentile))


def test_v3_import_maps_actions_proprio_tasks_success_and_frames(v3_imported):
    with DatasetReader(v3_imported, verify=True) as reader:
        assert reader.config["env"] == "lerobot" and reader.views == ("front", "wrist")
        assert reader.resolution == RES
        refs = {r.index: r for r in reader.episodes()}
        assert sorted(refs) == sorted(V3_EPISODES)
        for e, (n, task, success) in V3_EPISODES.items():
            ref = refs[e]
            ep = reader.load_episode(ref)
            T = n - 1  # the last LeRobot row's action has no recorded result: dropped
            assert ref.length == T and ref.seed == e and ref.policy == "recorded"
            assert ep.instruction == TASKS[task]
            assert ref.task == ("pick-up-the-red-cube" if task == 0 else "open-the-drawer")
            np.testing.assert_array_equal(ep.actions, _actions(e, n)[:T])
            np.testing.assert_array_equal(ep.proprio, _states(e, n).astype(np.float64))
            assert ep.states.shape == (T + 1, 0)
            # next.success row t is the flag after action t: frame t + 1's; the final row's is the verdict
            want_flags = np.concatenate([[False], success[:-1]])
            want_flags[-1] = success[-1]
            np.testing.assert_array_equal(ep.sim_success, want_flags)
            assert ref.success == success[-1]
            want_progress = np.arange(T + 1) / T if success[-1] else np.zeros(T + 1)
            np.testing.assert_allclose(ep.progress, want_progress, atol=1e-7)
            assert (ep.progress[-1] == 1.0) == ref.success
            for cam_i, (key, (h, w)) in enumerate(V3_CAMERAS.items()):
                got = ep.frames[key.rsplit(".", 1)[-1]]
                assert got.shape == (T + 1, RES, RES, 3) and got.dtype == np.uint8
                want = np.stack([_expected(_frame(e, t, cam_i, h, w)) for t in range(n)])
                mean, worst = _frame_errors(got, want)
                assert mean.max() < SYNTHETIC_MEAN_TOL and worst < SYNTHETIC_MAX_TOL, (e, key, mean, worst)


def test_v3_import_manifest_records_source_and_content_hash(v3_imported, v3_source, tmp_path):
    with DatasetReader(v3_imported, verify=True) as reader:
        m, cfg = reader.manifest, reader.config
        digests = {r.episode_id: episode_digests(reader.load_episode(r)) for r in reader.episodes()}
        assert digests == reader.episode_digests()
        assert m["content_hash"] == content_hash(digests)
        assert cfg["source"]["codebase_version"] == "v3.0" and cfg["source"]["fps"] == FPS
        assert cfg["source"]["cameras"] == {"observation.images.front": "front", "observation.images.wrist": "wrist"}
        assert cfg["source"]["robot_type"] == "so100" and cfg["source"]["path"] == str(v3_source.resolve())
        assert cfg["action_kind"] == m["action_kind"] == "delta"
        assert cfg["success_source"] == "column next.success"
        assert "time fraction" in cfg["progress_source"] and m["progress_source"] == cfg["progress_source"]
        assert cfg["instructions"] == {"pick-up-the-red-cube": TASKS[0], "open-the-drawer": TASKS[1]}
        # every task of two or more episodes has a test episode; the test split is Table 1's D_succ + D_fail
        for task in cfg["tasks"]:
            assert reader.episodes(split="test", task=task)
        assert {r.episode_id for r in reader.test_success()} | {r.episode_id for r in reader.test_failure()} == \
            {r.episode_id for r in reader.episodes(split="test")}
        recipe, content = reader.recipe_hash, reader.content_hash
    # the same source elsewhere, imported the same way: the same recipe and content
    moved = shutil.copytree(v3_source, tmp_path / "elsewhere")
    again = import_lerobot(moved, tmp_path / "again", resolution=RES, say=lambda *a: None)
    with DatasetReader(again) as reader:
        assert (reader.recipe_hash, reader.content_hash) == (recipe, content)
        assert reader.manifest["splits"] == m["splits"]


def test_v21_import_with_image_feature_and_success_csv(tmp_path):
    src = write_v21(tmp_path / "koch")
    csv = tmp_path / "success.csv"
    csv.write_text("episode_index,success\n0,true\n1,0\n2,yes\n")
    out = import_lerobot(src, tmp_path / "out", success_csv=csv, resolution=RES,
                         cameras={"observation.images.top": "top", "observation.image": "scene"},
                         say=lambda *a: None)
    verdict = {0: True, 1: False, 2: True}
    with DatasetReader(out, verify=True) as reader:
        assert reader.views == ("top", "scene") and reader.config["source"]["codebase_version"] == "v2.1"
        assert reader.config["success_source"] == "csv success.csv"
        for ref in reader.episodes():
            e, (n, task, _) = ref.index, V2_EPISODES[ref.index]
            ep = reader.load_episode(ref)
            assert ep.instruction == TASKS[task] and ref.success == verdict[e]
            assert not ep.sim_success[:-1].any()  # an episode-level verdict: the flag rises at the final frame
            np.testing.assert_array_equal(ep.actions, _actions(e, n)[:-1])
            np.testing.assert_array_equal(ep.proprio, _states(e, n).astype(np.float64))
            (vh, vw), (ih, iw) = V2_VIDEO[1], V2_IMAGE[1]
            want_top = np.stack([_expected(_frame(e, t, 0, vh, vw)) for t in range(n)])
            mean, worst = _frame_errors(ep.frames["top"], want_top)
            assert mean.max() < SYNTHETIC_MEAN_TOL and worst < SYNTHETIC_MAX_TOL
            # PNG in the parquet: lossless, so only the resize's rounding (none: the same resize) remains
            want_scene = np.stack([_expected(_frame(e, t, 1, ih, iw)) for t in range(n)])
            np.testing.assert_array_equal(ep.frames["scene"], want_scene)


@pytest.fixture(scope="module")
def exported_ffv1(suite_dataset, tmp_path_factory):
    return export_lerobot(suite_dataset, tmp_path_factory.mktemp("export_ffv1"), codec="ffv1", say=lambda *a: None)


def _round_trip(original_dir, exported, out, resolution):
    """Import ``exported`` and pair each episode with the original it was exported from."""
    import_lerobot(exported, out, resolution=resolution, say=lambda *a: None)
    episodes_meta = pd.read_parquet(exported / "meta/episodes/chunk-000/file-000.parquet")
    origin = dict(zip(episodes_meta["episode_index"], episodes_meta["harness/episode_id"]))
    return DatasetReader(original_dir), DatasetReader(out, verify=True), origin


def test_export_writes_the_v3_layout(exported_ffv1, suite_dataset):
    info = json.loads((exported_ffv1 / "meta/info.json").read_text())
    original = DatasetReader(suite_dataset)
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == len(original.episodes())
    for view in original.views:
        f = info["features"][f"observation.images.{view}"]
        assert f["dtype"] == "video" and f["shape"] == [original.resolution, original.resolution, 3]
        assert f["info"]["video.codec"] == "ffv1"
    for key in ("action", "observation.state", "next.success", "next.done", "task_index", "timestamp"):
        assert key in info["features"]
    episodes = pd.read_parquet(exported_ffv1 / "meta/episodes/chunk-000/file-000.parquet")
    data = pd.read_parquet(exported_ffv1 / "data/chunk-000/file-000.parquet")
    assert len(data) == info["total_frames"] == int(episodes["length"].sum())
    view = original.views[0]
    # episodes lie one after the other in the view's video: each one's span is its length at the fps
    starts = episodes[f"videos/observation.images.{view}/from_timestamp"].to_numpy()
    stops = episodes[f"videos/observation.images.{view}/to_timestamp"].to_numpy()
    np.testing.assert_allclose(stops - starts, episodes["length"] / info["fps"])
    np.testing.assert_allclose(starts[1:], stops[:-1])
    tasks = pd.read_parquet(exported_ffv1 / "meta/tasks.parquet")
    assert set(tasks.index) == {original.load_episode(r, views=()).instruction for r in original.episodes()}
    stats = json.loads((exported_ffv1 / "meta/stats.json").read_text())
    assert len(stats["action"]["mean"]) == info["features"]["action"]["shape"][0]
    # the splits lie in ranges of episode indices, train first
    assert set(info["splits"]) <= {"train", "val", "test"} and info["splits"]["train"].startswith("0:")


def test_round_trip_ffv1_is_exact(suite_dataset, exported_ffv1, tmp_path):
    original, back, origin = _round_trip(suite_dataset, exported_ffv1, tmp_path / "back", DatasetReader(
        suite_dataset).resolution)
    assert len(back.episodes()) == len(original.episodes())
    for ref in back.episodes():
        ep, want = back.load_episode(ref), original.load_episode(origin[ref.index])
        assert ep.instruction == want.instruction and ref.success == want.ref.success
        np.testing.assert_array_equal(ep.actions, want.actions)
        np.testing.assert_array_equal(ep.proprio, want.proprio)
        np.testing.assert_array_equal(ep.progress, want.progress)  # harness.progress comes back
        np.testing.assert_array_equal(ep.sim_success, want.sim_success)
        for view in original.views:
            np.testing.assert_array_equal(ep.frames[view], want.frames[view])
    assert back.config["progress_source"] == "column harness.progress"


def test_round_trip_h264_within_tolerance(suite_dataset, tmp_path):
    exported = export_lerobot(suite_dataset, tmp_path / "h264", codec="h264", say=lambda *a: None)
    original, back, origin = _round_trip(suite_dataset, exported, tmp_path / "back", DatasetReader(
        suite_dataset).resolution)
    for ref in back.episodes():
        ep, want = back.load_episode(ref), original.load_episode(origin[ref.index])
        assert ep.instruction == want.instruction and ref.success == want.ref.success
        np.testing.assert_array_equal(ep.actions, want.actions)
        np.testing.assert_array_equal(ep.proprio, want.proprio)
        for view in original.views:
            luma_mean, luma_p99 = _frame_errors(ep.frames[view] @ LUMA, want.frames[view] @ LUMA, percentile=99)
            rgb_mean, _ = _frame_errors(ep.frames[view], want.frames[view])
            assert luma_mean.max() < ROUND_TRIP_LUMA_MEAN_TOL and luma_p99 < ROUND_TRIP_LUMA_P99_TOL, \
                (ref.episode_id, view, luma_mean.max(), luma_p99)
            assert rgb_mean.max() < ROUND_TRIP_RGB_MEAN_TOL, (ref.episode_id, view, rgb_mean.max())


# ---- bad input ------------------------------------------------------------------------------------------------

def _copy(src, tmp_path):
    return shutil.copytree(src, tmp_path / "src")


def test_missing_info_json_is_named(tmp_path):
    (tmp_path / "src").mkdir()
    with pytest.raises(DatasetError, match=r"meta/info\.json: missing"):
        import_lerobot(tmp_path / "src", tmp_path / "out")
    with pytest.raises(DatasetError, match="not a directory.*hf download"):
        import_lerobot("lerobot/pusht", tmp_path / "out")


def test_unknown_codebase_version_is_named(v3_source, tmp_path):
    src = _copy(v3_source, tmp_path)
    info = json.loads((src / "meta/info.json").read_text())
    (src / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v1.6"}))
    with pytest.raises(DatasetError, match=r"info\.json: codebase_version 'v1\.6'; expected v3\.0"):
        import_lerobot(src, tmp_path / "out")


def test_unknown_camera_is_named(v3_source, tmp_path):
    with pytest.raises(ConfigError, match=r"camera 'observation\.images\.top' is not .*observation\.images\.front"):
        import_lerobot(v3_source, tmp_path / "out", cameras={"observation.images.top": "top"})


def test_action_width_change_is_named(tmp_path):
    src = write_v21(tmp_path / "koch", episodes={0: (8, 0, 4), 1: (9, 1, 5)})
    with pytest.raises(DatasetError, match=r"episode_000001\.parquet \(episode 1\): 'action' has width 5, "
                                           r"episode 0 has 4"):
        import_lerobot(src, tmp_path / "out", success_csv=_csv(tmp_path, {0: 1, 1: 0}))


def _csv(tmp_path, verdicts):
    path = tmp_path / "s.csv"
    path.write_text("episode_index,success\n" + "".join(f"{e},{v}\n" for e, v in verdicts.items()))
    return path


def test_no_success_source_names_both_options(tmp_path):
    src = write_v21(tmp_path / "koch", episodes={0: (6, 0, 4), 1: (7, 1, 4)})
    with pytest.raises(DatasetError, match="no success feature.*success_csv"):
        import_lerobot(src, tmp_path / "out")
    with pytest.raises(ConfigError, match=r"no verdict for episode\(s\) 1"):
        import_lerobot(src, tmp_path / "out", success_csv=_csv(tmp_path, {0: 1}))
    with pytest.raises(ConfigError, match=r"s\.csv:3: success 'maybe'"):
        import_lerobot(src, tmp_path / "out", success_csv=_csv(tmp_path, {0: 1, 1: "maybe"}))


def test_missing_video_and_bad_options_are_named(v3_source, v3_imported, tmp_path):
    src = _copy(v3_source, tmp_path)
    (src / "videos/observation.images.wrist/chunk-000/file-001.mp4").unlink()
    with pytest.raises(DatasetError, match=r"wrist/chunk-000/file-001\.mp4: missing video file"):
        import_lerobot(src, tmp_path / "out", resolution=RES, say=lambda *a: None)
    with pytest.raises(ConfigError, match="action_kind 'joint'"):
        import_lerobot(v3_source, tmp_path / "out2", action_kind="joint")
    with pytest.raises(ConfigError, match="already holds a harness dataset"):
        import_lerobot(v3_source, v3_imported)
    with pytest.raises(ConfigError, match="codec 'vp9'"):
        export_lerobot(v3_imported, tmp_path / "exp", codec="vp9")


# ---- the door in use: the CLI, then the suites on an imported dataset ----------------------------------------
@pytest.fixture(scope="module")
def imported_smoke(suite_dataset, tmp_path_factory):
    """The smoke dataset exported by ``harness data export`` (H.264) and imported back by ``harness data import``."""
    from harness.cli import main

    root = tmp_path_factory.mktemp("lerobot_cli")
    assert main(["data", "export", str(suite_dataset), "--format", "lerobot", "--out", str(root / "lerobot"),
                 "--codec", "h264"]) == 0
    assert main(["data", "import", str(root / "lerobot"), "--format", "lerobot", "--out", str(root / "imported"),
                 "--resolution", "32", "--quiet"]) == 0
    return root / "imported"


def test_suites_run_on_an_imported_dataset_and_the_oracle_is_refused_by_name(imported_smoke, smoke_profile,
                                                                            tmp_path):
    """controllability, consistency and sensitivity (own vs another chunk against the recorded future) with
    copy-last and a learned model (dworldeval, trained here on the imported data); the oracle needs the simulator
    the recorded data does not have, and says so."""
    from harness.errors import ConfigError
    from harness.results import RunResult
    from harness.runner import run_suite
    from harness.world_model import CapabilityError

    kw = dict(profile=smoke_profile, dataset=imported_smoke, show_progress=False, say=lambda *_: None)
    for suite in ("controllability", "consistency", "sensitivity"):
        run = run_suite(suite, models=["copy-last", "dworldeval"], out=tmp_path / suite, **kw)
        res = RunResult.load(run)
        assert set(res.models) >= {"copy-last", "dworldeval"} and res.dataset["env"] == "lerobot"
        for key in ("copy-last", "dworldeval"):
            values = [m.value for m in res.models[key].metrics.values() if m.n]
            assert values and all(np.isfinite(v) for v in values)
        assert "tokenized-oracle" not in res.models  # it replays the simulator too
    with pytest.raises(CapabilityError, match=r"oracle: needs the simulator, and dataset .* is recorded robot data "
                                              r"\(lerobot\)"):
        run_suite("controllability", models=["oracle"], out=tmp_path / "oracle", **kw)
    from harness.policy_eval.runner import run_policy_suite

    with pytest.raises(ConfigError, match="recorded robot data .* no simulator"):
        run_policy_suite("policy-eval", models=["copy-last"], out=tmp_path / "pe", **kw)
