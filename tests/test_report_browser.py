"""A real smoke run's report: its strips and videos, and report.html opened in a real headless Chromium.

One controllability run (oracle and copy-last on the smoke dataset, report built) serves every test here. The
browser test drives Debian's ``chromium`` through playwright (``scripts/setup.sh --test`` installs both) and
skips only where that browser is absent.
"""

from __future__ import annotations

import os
import shutil
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from harness.results import RunResult
from harness import videos as video
from harness.runner import run_suite
from reports import build_report

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

SUITE = "controllability"
# Debian's package (Ubuntu's names it chromium-browser); playwright's own browser download is not used
CHROMIUM = Path(shutil.which("chromium") or shutil.which("chromium-browser") or "/usr/bin/chromium")
VIEWPORT = 1280


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory, suite_dataset, smoke_profile) -> Path:
    run_dir = tmp_path_factory.mktemp("browser_run")
    run_suite(SUITE, models=["oracle", "copy-last"], profile=smoke_profile, dataset=suite_dataset, out=run_dir,
              show_progress=False, say=lambda m: None)
    build_report(run_dir)
    return run_dir


def test_strips_show_d_succ_and_d_fail_from_different_tasks_for_every_model(smoke_run):
    result = RunResult.load(smoke_run)
    assert set(result.models) == {"oracle", "copy-last"}
    shown = {}
    for key in result.models:
        mine = [e for e in result.rollouts if e["model"] == key]
        assert {e["verdict"] for e in mine} == {"D_succ", "D_fail"}, (key, mine)
        succ = {e["task"] for e in mine if e["verdict"] == "D_succ"}
        fail = {e["task"] for e in mine if e["verdict"] == "D_fail"}
        assert succ and fail and succ.isdisjoint(fail), f"{key}: D_succ and D_fail strips share a task ({mine})"
        shown[key] = sorted(e["rollout"] for e in mine)
        for e in mine:  # the verdict is the simulator's, as recorded in the dataset
            assert e["rollout"].startswith("expert/" if e["verdict"] == "D_succ" else "failure/")
            assert (smoke_run / e["file"]).is_file()
    assert shown["oracle"] == shown["copy-last"], "every model shows the same episodes"


def test_one_video_per_strip_episode_shows_ground_truth_and_every_model(smoke_run):
    import cv2

    from reports.figures import load_rollout
    from harness.videos import GROUND_TRUTH, compose_frames, video_title

    result = RunResult.load(smoke_run)
    by_video: dict[str, list[dict]] = {}
    for e in result.rollouts:
        by_video.setdefault(e["video"], []).append(e)
    assert sorted(by_video) == sorted(f"videos/{p.name}" for p in (smoke_run / "videos").iterdir())
    assert len(by_video) == len({e["rollout"] for e in result.rollouts}) >= 2
    for rel, entries in by_video.items():
        assert rel.endswith(".webm") and {e["model"] for e in entries} == set(result.models)
        loaded = {e["model"]: load_rollout(smoke_run, e) for e in entries}
        # what the video should show: ground truth, oracle, copy-last (the tables' order), side by side
        expected = compose_frames(video_title(entries[0], loaded["oracle"]), [(GROUND_TRUTH, loaded["oracle"].gt)]
                                  + [(k, loaded[k].pred) for k in ("oracle", "copy-last")], loaded["oracle"].chunk)
        cap = cv2.VideoCapture(str(smoke_run / rel))
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(f[..., ::-1])
        cap.release()
        assert len(frames) == len(expected) == loaded["oracle"].gt.shape[0], rel
        assert frames[0].shape == expected[0].shape and frames[0].shape[1] >= 3 * 128, rel
        for got, want in zip(frames, expected):  # lossy VP8: close, not equal
            diff = np.abs(got.astype(int) - want.astype(int)).mean()
            assert diff < 6, (rel, diff)


def test_report_embeds_the_videos_beside_the_strips(smoke_run):
    page = (smoke_run / "report" / "report.html").read_text()
    result = RunResult.load(smoke_run)
    for rel in {e["video"] for e in result.rollouts}:
        assert f'<video controls preload="auto" src="../{rel}">' in page
    assert page.index("rollouts_oracle.png") < page.index("<video")


def _file_path(url: str) -> Path:
    parsed = urllib.parse.urlparse(url)
    assert parsed.scheme == "file", f"{url}: the report must link only files of the run, not {parsed.scheme}:"
    return Path(urllib.request.url2pathname(parsed.path))


VIDEO_STATE = """async () => Promise.all(Array.from(document.querySelectorAll('video'), v => new Promise(done => {
    const report = () => done({src: v.currentSrc, ready: v.readyState, duration: v.duration, width: v.videoWidth,
                               error: v.error ? v.error.code : null});
    if (v.readyState >= 1 || v.error) return report();
    v.addEventListener('loadedmetadata', report, {once: true});
    v.addEventListener('error', report, {once: true});
    setTimeout(report, 15000);
})))"""

VIDEO_PLAYS = """async () => Promise.all(Array.from(document.querySelectorAll('video'), async v => {
    v.muted = true;
    try { await v.play(); } catch (e) { return {src: v.currentSrc, error: String(e)}; }
    await new Promise(r => setTimeout(r, 600));
    v.pause();
    return {src: v.currentSrc, time: v.currentTime, error: v.error ? v.error.code : null};
}))"""

# a decoded frame, drawn at 1 s: the share of its pixels that are not the white background (frames, labels)
VIDEO_FRAME = """async () => Promise.all(Array.from(document.querySelectorAll('video'), async v => {
    v.currentTime = 1.0;
    await new Promise(r => v.addEventListener('seeked', r, {once: true}));
    const c = document.createElement('canvas');
    c.width = v.videoWidth; c.height = v.videoHeight;
    const g = c.getContext('2d');
    g.drawImage(v, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    let drawn = 0;
    for (let i = 0; i < d.length; i += 4) if (d[i] + d[i + 1] + d[i + 2] < 600) drawn++;
    return {src: v.currentSrc, drawn: drawn / (d.length / 4)};
}))"""


def _count_frames(path: Path) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def test_report_in_headless_chromium(smoke_run):
    if not CHROMIUM.exists():
        pytest.skip(f"Debian's chromium is not installed ({CHROMIUM} is missing): `bash scripts/setup.sh --test` "
                    "installs it (or `apt-get install -y chromium`)")
    from playwright.sync_api import sync_playwright

    run_dir = smoke_run.resolve()
    html = run_dir / "report" / "report.html"
    with sync_playwright() as p:
        # as root Chromium refuses to start without --no-sandbox (a container's usual user); file access lets the
        # page read back a video frame it drew (a file:// video taints the canvas otherwise)
        browser = p.chromium.launch(executable_path=str(CHROMIUM),
                                    args=["--allow-file-access-from-files"]
                                    + (["--no-sandbox"] if os.geteuid() == 0 else []))
        try:
            page = browser.new_page(viewport={"width": VIEWPORT, "height": 900})
            page.goto(html.as_uri(), wait_until="load")
            title = page.title()
            images = page.evaluate("() => Array.from(document.images, i => ({src: i.currentSrc, "
                                   "ok: i.complete && i.naturalWidth > 0}))")
            links = page.evaluate("() => Array.from(document.querySelectorAll('[href], [src]'), e => "
                                  "new URL(e.getAttribute('href') || e.getAttribute('src'), document.baseURI).href)")
            page_width = page.evaluate("() => document.documentElement.scrollWidth")
            boxes = page.evaluate("""() => Array.from(document.querySelectorAll('table.report-table'), t => ({
                id: t.id, box: getComputedStyle(t.parentElement).overflowX,
                right: t.parentElement.getBoundingClientRect().right,
                nowrap: Array.from(t.querySelectorAll('td.label'), c => getComputedStyle(c).whiteSpace)}))""")
            videos = page.evaluate(VIDEO_STATE)
            played = page.evaluate(VIDEO_PLAYS)
            drawn = page.evaluate(VIDEO_FRAME)
        finally:
            browser.close()

    assert SUITE in title, title
    assert len(images) == 2 and all(i["ok"] for i in images), images  # the two models' strips
    for url in links:
        path = _file_path(urllib.parse.urldefrag(url)[0])
        assert path.resolve().is_relative_to(run_dir), f"{url} leaves the run directory {run_dir}"
        assert path.is_file(), f"{url}: no such file"
    assert page_width <= VIEWPORT, f"the page is {page_width} px wide at a {VIEWPORT}-px viewport"
    # (the progress table: the oracle predicts progress; copy-last has none)
    assert {b["id"] for b in boxes} == {"controllability_main", "controllability_all_metrics",
                                        "controllability_progress"}
    for b in boxes:
        assert b["box"] == "auto" and b["right"] <= VIEWPORT, b
        assert b["nowrap"] and set(b["nowrap"]) == {"nowrap"}, b
    assert len(videos) == 2, videos  # one per strip episode (D_succ, D_fail)
    for v in videos:
        assert v["error"] is None and v["ready"] >= 1 and v["width"] > 0, v
        assert isinstance(v["duration"], (int, float)) and 0 < v["duration"] < float("inf"), v
        # and the duration Chromium reads is the file's: its frames at the writer's rate (within one frame)
        n_frames = _count_frames(_file_path(urllib.parse.urldefrag(v["src"])[0]))
        assert abs(v["duration"] - n_frames / video.FPS) <= 1.0 / video.FPS, (v, n_frames)
    for v in played:
        assert v["error"] is None and v["time"] > 0, f"Chromium did not play {v['src']}: {v}"
    for v in drawn:  # robot, table and labels: about half the canvas (a blank or undecoded frame: ~0)
        assert v["drawn"] > 0.2, f"Chromium decoded no picture from {v['src']}: {v}"
