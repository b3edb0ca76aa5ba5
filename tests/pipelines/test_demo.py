"""`fabrivla-rl demo` end to end at tiny size: every stage, a report that agrees with the buffers, resume."""

import json
import shutil

import pytest
import torch

from fabrivla_rl.cli import main
from fabrivla_rl.data import RunBuffer
from tests.golden.reports import check_report, reseed
from tests.tiny_demo import TINY_DEMO

pytestmark = pytest.mark.slow
TINY = [*TINY_DEMO, "--no-progress"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    import contextlib
    import io

    out = tmp_path_factory.mktemp("demo") / "demo"
    reseed()  # the golden report's inputs, whatever ran before
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert main(["demo", "--out", str(out), *TINY]) == 0
    return out, printed.getvalue()


def test_demo_runs_every_stage_and_its_report_agrees_with_the_buffers(demo, capsys):
    from fabrivla_rl.policies.jcac import Calibration, load_head
    from fabrivla_rl.policies.jcac.conformal import joint_scores
    from fabrivla_rl.policies.jcac.decisions import load_decisions

    out, printed = demo
    stages = ("[1/7] scripted-expert", "[2/7] policy training", "[3/7] JCAC", "[4/7] closed loop", "[5/7] on-policy")
    for stage in (*stages, "[6/7] videos", "[7/7] report"):
        assert stage in printed
    report = json.loads((out / "report" / "report.json").read_text())
    md = (out / "report" / "report.md").read_text()
    # closed-loop success counts are the episode table's, per condition and per task
    rows = RunBuffer(out / "closed_loop" / "run").episode_rows()
    for condition, v in report["closed_loop"].items():
        mine = [r for r in rows if r.condition == condition]
        assert v["episodes"] == len(mine) == 2 and v["successes"] == sum(r.success for r in mine)
        assert all(r.length <= 40 for r in mine)  # the demo's horizon
        assert f"| `{condition}` | {v['successes']}/{v['episodes']} |" in md
    from fabrivla_rl.studies.demo.plan import DEFAULT_PERTURBATION

    assert set(report["closed_loop"]) == {"nominal", DEFAULT_PERTURBATION}
    # JCAC's test coverage is the one recomputed from the stored test decisions, the frozen head and q̂
    table, _ = load_decisions(out / "decisions" / "test")
    head, _ = load_head(out / "jcac" / "heads" / "transformer")
    cal = Calibration.load(out / "jcac" / "calibration_transformer.json")
    with torch.no_grad():
        sigma = head(table["prefix"], table["context"], table["state"])
    scores = joint_scores(table["reference"], table["prefix"], sigma)  # expert-state decisions: the whole prefix
    recomputed = (scores <= cal.q_hat).float().mean().item()
    assert report["calibration"]["JCAC"]["coverage"] == pytest.approx(recomputed)
    assert f"| JCAC | {recomputed:.3f} |" in md
    assert (
        report["heldout_prefix_mae"]
        == json.loads((out / "policy" / "train.json").read_text())["heldout_prefix_mae_policy"]
    )
    assert "not defined" in md or "AUROC" in md
    # the on-policy row: its artifact calibrated on the first half of the run's layouts, tested on the rest
    from fabrivla_rl.policies.jcac.on_policy import drawn_rows

    on_policy = Calibration.load(out / "on_policy" / "calibration_on_policy.json")
    assert on_policy.distribution == "on-policy" and on_policy.policy_fingerprint == cal.policy_fingerprint
    rows = drawn_rows(RunBuffer(out / "on_policy" / "run").decisions(), 4)
    row = report["on_policy"]["coverage"]["on-policy"]
    assert on_policy.n + row["n"] == len(rows) and row["covered"] == int(
        (rows["score"].double()[-row["n"] :] <= on_policy.q_hat).sum()
    )
    assert "## On-policy JCAC" in md and on_policy.label() in md
    # the top- and bottom-ranked episodes (the review page's order), replayed by seed: each came out as
    # stored (outcome and executed actions) and has its control-rate video where the page links it
    import imageio.v3 as iio

    from fabrivla_rl.studies.review_page import episode_cards, ranking_calibration

    cards = episode_cards(out / "closed_loop" / "run", ranking_calibration(cal, on_policy))
    order = [c["item"] for c in cards]
    videos = sorted(report["videos"], key=lambda v: v["rank"])
    assert [v["item"] for v in videos] == order[:2] + order[-2:] and all(v["matches"] for v in videos)
    lengths = {r.item: r.length for r in RunBuffer(out / "closed_loop" / "run").episode_rows()}
    for v in videos:
        frames = iio.imread(out / "report" / v["video"])
        assert frames.shape[0] == lengths[v["item"]] + 1 and f"[mp4]({v['video']})" in md
    for png in ("calibration_report.png", "stress_report.png", "loss.png"):
        assert (out / "report" / png).stat().st_size > 1000
    # a rerun resumes: every completed stage is skipped and the counts do not change; the report's
    # time stays the whole demo's (each stage's longest run), not the seconds the resume took
    stage_seconds = report["stage_seconds"]
    assert len(stage_seconds) == 6 and report["seconds"] == pytest.approx(sum(stage_seconds.values()))
    assert main(["demo", "--out", str(out), *TINY]) == 0
    again = capsys.readouterr().out
    assert again.count("done already, skipped") == 4
    resumed = json.loads((out / "report" / "report.json").read_text())
    assert resumed["closed_loop"] == report["closed_loop"]
    assert all(resumed["stage_seconds"][k] >= v for k, v in stage_seconds.items())
    # other settings on the same directory are refused in one line
    assert main(["demo", "--out", str(out), *TINY[:-1], "--episodes", "3", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "other settings (episodes)" in err[0]


def _chromium():
    import shutil

    binary, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if not (binary and driver):
        pytest.skip("Chromium is not installed (scripts/setup.sh installs chromium and chromium-driver as root)")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e .[test])")
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=webdriver.ChromeService(executable_path=driver))


def test_review_page_in_a_headless_browser(demo, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    out, _ = demo
    page = out / "report" / "review.html"
    browser = _chromium()
    try:
        browser.get(page.resolve().as_uri())
        rows = browser.find_elements(By.CSS_SELECTOR, "tr.episode")
        rows_in_buffer = RunBuffer(out / "closed_loop" / "run").episode_rows()
        assert len(rows) == len(rows_in_buffer) == 4
        scores = [float(r.get_attribute("data-score")) for r in rows if r.get_attribute("data-score")]
        assert scores == sorted(scores, reverse=True) and len(scores) == 4  # descending comparable risk
        # the default order is the task-comparable risk of the on-policy calibration, the raw radius a column
        from fabrivla_rl.policies.jcac import Calibration

        ranks = Calibration.load(out / "on_policy" / "calibration_on_policy.json")
        table = RunBuffer(out / "closed_loop" / "run").decisions()
        for r in rows:
            item = int(r.find_element(By.TAG_NAME, "small").text.rsplit("item ", 1)[1])
            mine = table["item"] == item
            task = next(e.task for e in rows_in_buffer if e.item == item)
            expected = max(ranks.risk(task, s) for s in table["sigma"][mine].flatten(1).amax(1).double().tolist())
            assert float(r.get_attribute("data-score")) == pytest.approx(expected)
            assert float(r.get_attribute("data-raw")) == pytest.approx(float(table["max_radius"][mine].max()))
        label = browser.find_element(By.ID, "calibration").text
        assert "Boxes: expert states (nominal)" in label and "on-policy states under nominal" in label
        assert len(browser.find_elements(By.CSS_SELECTOR, "#task-context tbody tr")) == 1
        assert all(len(r.find_elements(By.TAG_NAME, "img")) > 0 for r in rows)  # the frames the policy saw
        assert browser.save_screenshot(str(tmp_path / "review.png")) and (tmp_path / "review.png").stat().st_size > 5000
        # a filter hides what it should: one condition only
        Select(browser.find_element(By.ID, "f-condition")).select_by_value("nominal")
        visible = [r for r in rows if r.is_displayed()]
        assert len(visible) == 2 and all(r.get_attribute("data-condition") == "nominal" for r in visible)
        assert browser.find_element(By.ID, "count").text == "2 shown"
        Select(browser.find_element(By.ID, "f-condition")).select_by_value("")
        assert sum(r.is_displayed() for r in rows) == 4
        # sorting by the raw radius reorders the rows and renumbers the rank column; back again restores the order
        Select(browser.find_element(By.ID, "sort")).select_by_value("raw")
        resorted = browser.find_elements(By.CSS_SELECTOR, "tr.episode")
        raws = [float(r.get_attribute("data-raw")) for r in resorted]
        assert raws == sorted(raws, reverse=True)
        assert [r.find_element(By.TAG_NAME, "td").text for r in resorted] == ["1", "2", "3", "4"]
        Select(browser.find_element(By.ID, "sort")).select_by_value("score")
        again = browser.find_elements(By.CSS_SELECTOR, "tr.episode")
        assert [r.get_attribute("data-order") for r in again] == ["1", "2", "3", "4"]
        errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
        assert not errors, errors
    finally:
        browser.quit()


def test_demo_settings_are_checked_before_anything_runs(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "d"), "--dev", "3", "--no-progress"]) == 2
    assert "at least 9 decisions" in capsys.readouterr().err
    assert main(["demo", "--out", str(tmp_path / "d"), "--perturbation", "sunshine@2"]) == 2
    assert not (tmp_path / "d").exists()


def test_the_published_report_recomputes_from_its_tables_with_pandas_alone(demo, tmp_path, capsys):
    from tests.study_tables import assert_headlines_recompute

    out, _ = demo
    dest = tmp_path / "results" / "demo"
    (dest / "stale").mkdir(parents=True)  # what a previous publish left is replaced, not merged
    assert main(["demo", "--out", str(out), *TINY, "--publish", str(dest)]) == 0
    assert f"into {dest}" in capsys.readouterr().out and not (dest / "stale").exists()
    published, made = (json.loads(p.read_text()) for p in (dest / "report.json", out / "report" / "report.json"))
    assert published["videos"] and all((dest / v["video"]).stat().st_size > 1000 for v in published["videos"])
    assert {**published, "videos": None} == {**made, "videos": None}  # the same report, its video links moved
    markdown = (dest / "report.md").read_text()
    assert all(f"]({v['video']})" in markdown for v in published["videos"]) and "](../" not in markdown
    assert sorted(p.name for p in (dest / "tables").iterdir()) == ["closed_loop", "on_policy"]
    assert_headlines_recompute(dest, "demo")
    if shutil.which("chromium") and shutil.which("chromedriver"):  # the review page, as a screenshot
        assert (dest / "review_page.png").stat().st_size > 5000
    report = json.loads((dest / "report.json").read_text())
    report["closed_loop"]["nominal"]["successes"] += 1  # edited by hand: the check names the figure
    (dest / "report.json").write_text(json.dumps(report))
    from fabrivla_rl.reproduce.headlines import check_demo

    assert any(line.startswith("nominal (episodes, successes)") for line in check_demo(dest, report))
    # --publish into --out itself is refused before anything runs
    assert main(["demo", "--out", str(out), *TINY, "--publish", str(out)]) == 2
    assert "another folder than --out" in capsys.readouterr().err


def test_a_screenshot_chromium_keeps_failing_is_skipped_in_one_line_after_its_tries(tmp_path, monkeypatch):
    """The published report does not depend on the browser: a chromedriver that times out is retried, then named."""
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed (pip install -e .[test])")
    from selenium.common.exceptions import TimeoutException

    from fabrivla_rl.studies.demo import publish

    tries = []

    def timing_out(*args, **kwargs):
        tries.append(1)
        raise TimeoutException("timeout\nfrom aborted by navigation")

    monkeypatch.setattr(publish.shutil, "which", lambda name: f"/usr/bin/{name}")
    monkeypatch.setattr(webdriver, "Chrome", timing_out)
    page = tmp_path / "review.html"
    page.write_text("<html><body>review</body></html>")
    why_not = publish.screenshot(page, tmp_path / "shot.png")
    assert why_not == f"Chromium failed {publish.SCREENSHOT_TRIES} times (timeout)" and "\n" not in why_not
    assert len(tries) == publish.SCREENSHOT_TRIES > 1 and not (tmp_path / "shot.png").exists()


def test_the_report_is_the_golden_one(demo):
    out = demo[0]
    check_report("demo", out / "report" / "report.json", out, [out / "policy"])


def test_the_review_pages_video_links_are_relative_and_play_in_chromium(tmp_path):
    from selenium.webdriver.common.by import By

    from fabrivla_rl.studies.review_page import write_review_page

    run = tmp_path / "run"
    common = ["--suite", "tests.toy_suite:SUITE", "--policy", "random", "--tasks", "all", "--episodes", "1"]
    assert (
        main(
            ["collect", *common, "--image-size", "28", "--workers", "1", "--video", "--no-progress", "--out", str(run)]
        )
        == 0
    )
    page = write_review_page(run, tmp_path / "report" / "review.html")
    browser = _chromium()
    try:
        browser.get(page.resolve().as_uri())
        links = [a.get_attribute("href") for a in browser.find_elements(By.CSS_SELECTOR, "a.video")]
        rows = RunBuffer(run).episode_rows()
        assert len(links) == len(rows) == 2
        html_text = page.read_text()
        assert "file://" not in html_text and '"../run/videos/' in html_text  # relative to the page
        # the H.264 file plays: Chromium reads its metadata and a positive duration
        duration = browser.execute_async_script(
            "const done = arguments[arguments.length - 1]; const v = document.createElement('video');"
            "v.onloadedmetadata = () => done(v.duration); v.onerror = () => done(-1); v.src = arguments[0];",
            links[0],
        )
        assert duration > 0
    finally:
        browser.quit()
