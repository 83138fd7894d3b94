"""The dashboard in a real browser: Debian's Chromium, headless, driven by Playwright.

One real server process; the tests run in order on it (capture first, the other
pages use that serve). Screenshots of every page go to test-artifacts/dashboard/.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest

from server_process import PASSWORD, Server

playwright_sync = pytest.importorskip("playwright.sync_api")
CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip("Debian's chromium is not installed (apt-get install chromium)",
                allow_module_level=True)

ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts" / "dashboard"
TIMEOUT_MS = 240_000


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    data = tmp_path_factory.mktemp("dash") / "data"
    s = Server(data)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def browser():
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with playwright_sync.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=[
            "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
            "--no-sandbox"])
        yield b
        b.close()


@pytest.fixture(scope="module")
def coach_page(server, browser):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    page = ctx.new_page()
    page.goto(server.url + "/")
    page.fill("input[name=username]", "admin")
    page.fill("input[name=password]", PASSWORD)
    page.click("button[type=submit]")
    page.wait_for_selector("text=Capture a serve")
    yield page
    ctx.close()


def shot(page, name: str) -> None:
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


@pytest.fixture(scope="module")
def captured(coach_page, server):
    """Capture one simulated serve from the Capture page and wait for its spin."""
    page = coach_page
    page.fill("#new-player-name", "Ann")
    page.click("#add-player")
    page.wait_for_function("document.querySelector('#player').value !== ''")
    page.click("#new-session")
    page.wait_for_function("document.querySelector('#session').value !== ''")
    # Limits are enforced while typing.
    page.fill("#top", "8")
    page.fill("#bottom", "8")
    assert "does not allow" in page.inner_text("#limit-err")
    assert page.is_disabled("#capture")
    page.fill("#bottom", "2")
    assert page.inner_text("#limit-err") == "" and page.is_enabled("#capture")
    # Every stage text and bar width the job shows on its way.
    page.evaluate("""() => {
      window.seen = [];
      const note = () => window.seen.push([document.querySelector('#stage').textContent,
                                           document.querySelector('#bar').style.width]);
      new MutationObserver(note).observe(document.querySelector('#stage'),
                                         { childList: true, characterData: true, subtree: true });
    }""")
    page.click("#capture")
    page.wait_for_selector("[data-testid=pre_bounce-rps]", timeout=TIMEOUT_MS)
    shot(page, "capture")
    rps = float(page.inner_text("[data-testid=pre_bounce-rps]").split()[0])
    serves = httpx.get(server.url + "/api/serves", headers=server.h).json()["items"]
    return {"rps": rps, "serve": serves[0], "progress": page.evaluate("window.seen")}


def test_capture_shows_the_spin(captured) -> None:
    truth = json.loads(Path(captured["serve"]["capture_dir"] + ".truth.json").read_text())
    assert captured["rps"] == pytest.approx(truth["segments"][0]["spin_rps"], rel=0.03)


def test_capture_progress_names_each_stage_and_only_moves_forward(captured) -> None:
    seen = captured["progress"]
    texts = [t for t, _ in seen]
    assert any(t.startswith("Recording — ") and t.endswith(" frames") for t in texts), texts
    assert any(t.startswith("Finding the ball and markers — ") and t.endswith(" frames")
               for t in texts), texts
    assert texts[-1] == "Done", texts
    for t in texts:  # only frames are counted in frames, the spin in segments
        assert t.endswith(" frames") == t.startswith(("Recording", "Finding")), t
        assert not t.startswith("Measuring the spin") or t.endswith(" / 2 segments"), t
    widths = [float(w.rstrip("%")) for _, w in seen if w]
    assert widths == sorted(widths) and widths[-1] == 100, seen


def test_serve_detail_loads_the_3d_view(coach_page, captured, server) -> None:
    page = coach_page
    page.click("text=details and 3D view")
    page.wait_for_selector("#viewer", timeout=60_000)
    frame = page.frame_locator("#viewer")
    frame.locator("canvas").first.wait_for(timeout=60_000)
    page.wait_for_timeout(3000)  # let the scene arrive and render
    token = page.evaluate("document.querySelector('#viewer').src").rstrip("/").split("/")[-1]
    r = httpx.put(f"{server.url}/api/views/{token}", headers=server.h,
                  json={"serve_ids": [captured["serve"]["id"]]})
    assert r.status_code == 200 and r.json()["clients"] >= 1, r.text  # the frame connected
    shot(page, "serve-detail")
    res = httpx.get(f"{server.url}/api/serves/{captured['serve']['id']}",
                    headers=server.h).json()["result"]
    est = res["trigger_skew_estimate"]  # the simulated rig triggers both cameras at once
    assert not est["compensated"] and res["trigger_skew_ms"] == 0.0, est
    assert page.inner_text("[data-testid=skew]") == \
        f"{est['ms']:.3f} ± {est['uncertainty_ms']:.3f} ms, too small to compensate"


def test_history_filter_and_csv_export(coach_page, captured, tmp_path) -> None:
    page = coach_page
    page.goto(page.url.split("#")[0] + "#/history")
    page.wait_for_selector("#serves tbody tr")
    page.select_option("select[name=spin_type]", "backspin")
    page.click("#filters button[type=submit]")
    page.wait_for_function("document.querySelectorAll('#serves tbody tr').length === 0")
    page.select_option("select[name=spin_type]", "topspin")
    page.click("#filters button[type=submit]")
    page.wait_for_function("document.querySelectorAll('#serves tbody tr').length === 1")
    with page.expect_download() as dl:
        page.click("#export")
    path = tmp_path / "export.csv"
    dl.value.save_as(path)
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    assert len(rows) == 1 and rows[0]["serve id"] == str(captured["serve"]["id"])
    assert float(rows[0]["pre spin (rps)"]) == pytest.approx(captured["rps"], abs=0.06)
    shot(page, "history")


def test_rig_page_corner_clicks_give_the_residual(coach_page, captured, server) -> None:
    from spinscope.rig import TABLE_CORNERS_WORLD, project, rig_from_dict

    page = coach_page
    page.goto(page.url.split("#")[0] + "#/rig")
    page.wait_for_selector("#load-frames")
    page.click("#load-frames")
    page.wait_for_function("document.querySelector('#cv-left').width > 300 && "
                           "document.querySelector('#cv-right').width > 300")
    rig_id = captured["serve"]["rig_id"] or 1
    rig = rig_from_dict(httpx.get(f"{server.url}/api/rigs/{rig_id}",
                                  headers=server.h).json()["rig_json"])
    for view in ("left", "right"):
        canvas = page.locator(f"#cv-{view}")
        canvas.scroll_into_view_if_needed()
        box = canvas.bounding_box()
        W, H = rig.image_size
        for u, v in project(rig, TABLE_CORNERS_WORLD, view):
            assert np.isfinite(u) and 0 <= u < W and 0 <= v < H
            canvas.click(position={"x": u * box["width"] / W, "y": v * box["height"] / H})
        assert page.inner_text(f"#n-{view}") == "4/4"
    page.click("#fit-corners")
    page.wait_for_selector("[data-testid=corner-residual]")
    text = page.inner_text("[data-testid=corner-residual]")
    assert "RMS residual" in text and "% of its size" in text, text
    rms = float(text.split("RMS residual ")[1].split()[0])
    # A screen pixel is ~2.4 image pixels here; at the far corners (4.3 m, 0.74 m
    # baseline) that is ~2 cm of depth: the exact corners, clicked, stay under it.
    assert rms < 20.0
    shot(page, "rig")


def test_rig_page_proposes_corners_the_user_sees_and_can_drag(coach_page, captured,
                                                              server) -> None:
    page = coach_page
    base = page.url.split("#")[0]
    page.goto(base + "#/history")  # leave the rig page, so it is drawn afresh
    page.wait_for_selector("#load-frames", state="detached")
    page.goto(base + "#/rig")
    page.wait_for_selector("#load-frames")
    page.click("#load-frames")
    page.wait_for_function("!document.querySelector('#propose-corners').disabled")
    page.click("#propose-corners")
    page.wait_for_selector("[data-testid=proposal]", timeout=60_000)
    text = page.inner_text("[data-testid=proposal]")
    assert "score" in text and "within" in text, text
    assert page.inner_text("#n-left") == "4/4" and page.inner_text("#n-right") == "4/4"
    # The user sees them: the yellow cross of each proposed corner is on the canvas.
    rig_id = captured["serve"]["rig_id"] or 1
    prop = httpx.post(f"{server.url}/api/rigs/{rig_id}/corners/propose",
                      json={"serve_id": captured["serve"]["id"]}, headers=server.h).json()
    for view in ("left", "right"):
        for u, v in prop[view]:
            rgb = page.evaluate(f"""() => Array.from(document.querySelector('#cv-{view}')
                .getContext('2d').getImageData({round(u) + 9}, {round(v)}, 1, 1).data)""")
            assert rgb[:3] == [255, 255, 0], (view, u, v, rgb)
    page.evaluate("document.getElementById('corner-out').innerHTML = ''")
    page.click("#fit-corners")
    page.wait_for_selector("[data-testid=corner-residual]")
    first = page.inner_text("[data-testid=corner-residual]")
    rms_first = float(first.split("RMS residual ")[1].split()[0])
    assert rms_first < 20.0, first
    # Drag the left view's c0 some 25 image pixels: the fit takes the moved corner.
    canvas = page.locator("#cv-left")
    canvas.scroll_into_view_if_needed()
    box = canvas.bounding_box()
    scale = box["width"] / page.evaluate("document.querySelector('#cv-left').width")
    u, v = prop["left"][0]
    x0, y0 = box["x"] + u * scale, box["y"] + v * scale
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x0 + 25 * scale, y0 + 5 * scale, steps=5)
    page.mouse.up()
    assert page.inner_text("#n-left") == "4/4"  # moved, not a fifth corner
    page.evaluate("document.getElementById('corner-out').innerHTML = ''")
    page.click("#fit-corners")
    page.wait_for_selector("[data-testid=corner-residual]")
    moved = page.inner_text("[data-testid=corner-residual]")
    assert "RMS residual" in moved or "do not form" in moved, moved
    if "RMS residual" in moved:
        assert float(moved.split("RMS residual ")[1].split()[0]) > rms_first + 5, moved
    shot(page, "rig-proposal")


def test_rig_page_checks_the_rig_and_shows_a_calibration_report(coach_page, tmp_path) -> None:
    from test_rig_setup import board_zip

    page = coach_page
    base = page.url.split("#")[0]
    page.goto(base + "#/history")
    page.wait_for_selector("#run-check", state="detached")
    page.goto(base + "#/rig")
    page.wait_for_selector("#run-check")
    page.click("#run-check")
    page.wait_for_selector("[data-testid=rig-check]")
    table = page.inner_text("[data-testid=rig-check]")
    for item in ("ball size", "depth error", "table in view", "fastest spin", "alias"):
        assert item in table, table
    zpath = tmp_path / "boards.zip"
    zpath.write_bytes(board_zip())
    page.fill("#cal-up input[name=name]", "bench")
    page.fill("#cal-up input[name=square_mm]", "25")
    page.set_input_files("#cal-up input[name=file]", str(zpath))
    page.click("#cal-up button[type=submit]")
    page.wait_for_selector("[data-testid=cal-report]", timeout=120_000)
    rep = page.inner_text("[data-testid=cal-report]")
    assert "stereo RMS" in rep and "epipolar RMS" in rep and "boards covered" in rep, rep
    assert page.locator("[data-testid=cal-report] tbody tr").count() >= 8
    shot(page, "rig-calibration")


def test_calibration_page_draws_the_reference_curves(coach_page) -> None:
    page = coach_page
    page.goto(page.url.split("#")[0] + "#/calibration")
    page.wait_for_selector("#fit-pre:has-text('R²')")
    assert "30 serves" in page.inner_text("#fit-pre")
    page.click("#plan button[type=submit]")
    page.wait_for_selector("#plans table")
    shot(page, "calibration")


def test_a_player_cannot_open_another_players_serve(browser, captured, server) -> None:
    h = server.h
    bob = httpx.post(server.url + "/api/players", headers=h, json={"name": "Bob"}).json()
    httpx.post(server.url + "/api/users", headers=h, json={
        "username": "bob", "password": "bob-pass-1", "role": "player", "player_id": bob["id"]})
    ctx = browser.new_context(viewport={"width": 1024, "height": 768})
    page = ctx.new_page()
    page.goto(server.url + "/")
    page.fill("input[name=username]", "bob")
    page.fill("input[name=password]", "bob-pass-1")
    page.click("button[type=submit]")
    page.wait_for_selector("text=Serve history")
    assert page.locator("#serves tbody tr").count() == 0
    assert not page.is_visible("nav a[href='#/capture']")
    page.goto(server.url + f"/#/serve/{captured['serve']['id']}")
    page.wait_for_selector(".panel.err")
    assert "own serves only" in page.inner_text(".panel.err")
    shot(page, "player-forbidden")
    ctx.close()


def teardown_module() -> None:
    for p in ARTIFACTS.glob("*.tmp"):
        shutil.rmtree(p, ignore_errors=True)
