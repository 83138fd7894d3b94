"""The dashboard in a real browser: Debian's Chromium, headless, driven by Playwright.

One real server process; the tests run in order on it (capture first, the other
pages use that serve). Screenshots of every page go to test-artifacts/dashboard/.
"""

from __future__ import annotations

import csv
import io
import json
import math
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


def log_in(page, url: str, user: str = "admin", password: str = PASSWORD) -> None:
    page.goto(url + "/")
    page.fill("input[name=username]", user)
    page.fill("input[name=password]", password)
    page.click("button[type=submit]")
    page.wait_for_selector("#nav:not([hidden])")


@pytest.fixture(scope="module")
def coach_page(server, browser):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900}, accept_downloads=True)
    page = ctx.new_page()
    log_in(page, server.url)
    page.wait_for_selector("text=Capture a serve")
    yield page
    ctx.close()


def shot(page, name: str) -> None:
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


@pytest.fixture(scope="module")
def captured(coach_page, server):
    """Capture one simulated serve from the Capture page, reload the page while
    it records, and wait for its spin on the reloaded page."""
    page = coach_page
    page.fill("#new-player-name", "Ann")
    page.click("#add-player")
    page.wait_for_function("document.querySelector('#player').value !== ''")
    assert "Ann added" in page.inner_text("#setup-msg")
    # A blank name is refused in words, and the message clears on the next success.
    page.fill("#new-player-name", "   ")
    page.click("#add-player")
    page.wait_for_selector("#setup-msg:has-text('blank')")
    page.click("#new-session")
    page.fill("#session-name", "  Tuesday squad ")
    page.click("#session-form button[type=submit]")
    page.wait_for_function("document.querySelector('#session option:checked')?"
                           ".textContent.startsWith('Tuesday squad')")
    assert "blank" not in page.inner_text("#setup-msg")
    page.select_option("#player", label="Ann")
    # Limits are enforced while typing.
    page.fill("#top", "8")
    page.fill("#bottom", "8")
    assert "does not allow" in page.inner_text("#limit-err")
    assert page.is_disabled("#capture")
    page.fill("#bottom", "2")
    page.fill("#label", "drill 3")
    assert page.inner_text("#limit-err") == "" and page.is_enabled("#capture")
    watch = """() => {
      window.seen = [];
      const note = () => window.seen.push([document.querySelector('#stage').textContent,
                                           document.querySelector('#bar').style.width]);
      new MutationObserver(note).observe(document.querySelector('#stage'),
                                         { childList: true, characterData: true, subtree: true });
    }"""
    page.evaluate(watch)
    page.click("#capture")
    # A second tab on the history: the serve shows as being recorded, then
    # its numbers arrive without a reload.
    other = page.context.new_page()
    other.goto(server.url + "/")
    other.evaluate("t => sessionStorage.setItem('token', t)",
                   page.evaluate("sessionStorage.getItem('token')"))
    other.goto(server.url + "/#/history")
    other.reload()  # the app reads its login when it loads
    other.wait_for_selector("#serves tbody tr")
    status_while_running = other.inner_text("#serves tbody tr td:last-child")
    # Part of the way through the recording, the coach reloads the page.
    page.wait_for_function("""() => { const m = document.querySelector('#stage').textContent
        .match(/^Recording — (\\d+) \\/ (\\d+) frames/);
        return m && +m[1] > 0 && +m[1] < +m[2]; }""", timeout=TIMEOUT_MS)
    before = page.evaluate("window.seen")
    page.reload()
    page.wait_for_selector("#capture")
    page.evaluate(watch)
    # The reloaded page finds the running capture: its settings, a busy button, progress.
    page.wait_for_function("document.querySelector('#stage').textContent.trim() !== ''",
                           timeout=60_000)
    reattached = {"top": page.input_value("#top"), "bottom": page.input_value("#bottom"),
                  "label": page.input_value("#label"), "disabled": page.is_disabled("#capture"),
                  "player": page.eval_on_selector("#player", "s => s.selectedOptions[0].text")}
    page.wait_for_selector("[data-testid=pre_bounce-spin]", timeout=TIMEOUT_MS)
    shot(page, "capture")
    # the result is above the fold on a 1024 × 768 laptop
    page.set_viewport_size({"width": 1024, "height": 768})
    box = page.locator("[data-testid=pre_bounce-spin]").bounding_box()
    above_fold = bool(box and box["y"] + box["height"] <= 768)
    page.set_viewport_size({"width": 1280, "height": 900})
    other.wait_for_selector("#serves tbody tr:has-text('measured')", timeout=60_000)
    history_row = other.inner_text("#serves tbody tr")
    other.close()
    rps = float(page.inner_text("[data-testid=pre_bounce-spin] [data-spin]"))
    serves = httpx.get(server.url + "/api/serves", headers=server.h).json()["items"]
    return {"rps": rps, "serve": serves[0], "before_reload": before,
            "progress": page.evaluate("window.seen"), "reattached": reattached,
            "above_fold": above_fold, "history_running": status_while_running,
            "history_done": history_row}


def test_capture_shows_the_spin(captured) -> None:
    truth = json.loads(Path(captured["serve"]["capture_dir"] + ".truth.json").read_text())
    assert captured["rps"] == pytest.approx(truth["segments"][0]["spin_rps"], rel=0.03)
    assert captured["serve"]["label"] == "drill 3"


def test_a_reload_mid_capture_reattaches_to_the_running_serve(captured) -> None:
    r = captured["reattached"]
    assert (r["top"], r["bottom"], r["label"], r["player"]) == ("8", "2", "drill 3", "Ann"), r
    assert r["disabled"], "Capture must stay disabled while the serve records"


def test_the_result_is_above_the_fold_and_the_history_updates_by_itself(captured) -> None:
    assert captured["above_fold"]
    assert captured["history_running"].endswith("…"), captured["history_running"]
    row = captured["history_done"]
    assert "done" in row and f"{captured['rps']:.1f}" in row, row


def test_capture_progress_names_each_stage_and_only_moves_forward(captured) -> None:
    before, after = captured["before_reload"], captured["progress"]
    texts = [t for t, _ in before + after]
    rec = [t for t in texts if t.startswith("Recording — ")]
    assert rec and all(t.endswith(" frames") for t in rec), texts
    # the recording itself moves the bar (it sat at 0 / 300 for minutes)
    counts = [int(t.split("— ")[1].split(" /")[0]) for t in rec]
    assert len(set(counts)) >= 2 and 0 < max(counts), counts
    assert any(t.startswith("Finding the ball and markers — ") and t.endswith(" frames")
               for t in texts), texts
    assert texts[-1] == "Done", texts
    for t in texts:  # only frames are counted in frames, the spin in segments
        assert t.endswith(" frames") == t.startswith(("Recording", "Finding")), t
        assert not t.startswith("Measuring the spin") or t.endswith(" / 2 segments"), t
    for seen in (before, after):
        widths = [float(w.rstrip("%")) for _, w in seen if w]
        assert widths == sorted(widths), seen
    assert float(after[-1][1].rstrip("%")) == 100


def _table_blue(png: bytes) -> tuple[float, float, float]:
    """Share of the frame in the table's blue (its lit and shaded faces), and
    where that blue is, as fractions of the frame's width and height."""
    import cv2

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > 110) & (b - r > 60) & (b - g > 30)
    if not blue.any():
        return 0.0, -1.0, -1.0
    ys, xs = np.nonzero(blue)
    return float(blue.mean()), float(xs.mean() / blue.shape[1]), float(ys.mean() / blue.shape[0])


def test_the_3d_view_shows_the_table_without_a_click(coach_page, captured, server) -> None:
    page = coach_page
    page.goto(page.url.split("#")[0] + f"#/serve/{captured['serve']['id']}")
    page.wait_for_selector("#viewer", timeout=60_000)
    frame = page.frame_locator("#viewer")
    frame.locator("canvas").first.wait_for(timeout=60_000)
    page.wait_for_timeout(4000)  # let the scene arrive and render; nothing is clicked
    png = page.locator("#viewer").screenshot()
    (ARTIFACTS / "3d-view.png").write_bytes(png)
    # The whole table fills ~8 % of this wide frame; blank (the old failure) is 0.
    share, cx, cy = _table_blue(png)
    assert share > 0.04, f"only {share:.1%} of the 3D frame is table-blue"
    assert 0.25 < cx < 0.75 and 0.25 < cy < 0.75, ("the table is not framed", cx, cy)
    # viser's developer panel is not open: no websocket URL, dev settings or scene tree
    for text in ("Dev Settings", "Scene tree", "ws://"):
        assert not frame.get_by_text(text).first.is_visible(), text
    token = page.evaluate("document.querySelector('#viewer').src").split("/viser/v/")[1] \
        .split("/")[0]
    r = httpx.put(f"{server.url}/api/views/{token}", headers=server.h,
                  json={"serve_ids": [captured["serve"]["id"]]})
    assert r.status_code == 200 and r.json()["clients"] >= 1, r.text  # the frame connected
    # the flight from above and from the side, with the net clearance in words
    assert "above the net" in page.inner_text("[data-testid=net-clearance]") or \
        "below" in page.inner_text("[data-testid=net-clearance]")
    assert page.evaluate("window.Chart.getChart(document.querySelector('#flight-side'))"
                         ".data.datasets.at(-1).data.length") > 20
    shot(page, "serve-detail")
    res = httpx.get(f"{server.url}/api/serves/{captured['serve']['id']}",
                    headers=server.h).json()["result"]
    est = res["trigger_skew_estimate"]  # the simulated rig triggers both cameras at once
    assert not est["compensated"] and res["trigger_skew_ms"] == 0.0, est
    assert page.inner_text("[data-testid=skew]") == \
        f"{est['ms']:.3f} ± {est['uncertainty_ms']:.3f} ms, too small to compensate"
    # confidence in words beside each reading, and the clock to 15 minutes
    assert page.locator("[data-testid=confidence]").count() >= 2
    assert page.inner_text("[data-phase=pre_bounce] [data-testid=clock]") == "9:00"


def _spin_texts(page) -> list[str]:
    return page.eval_on_selector_all("[data-spin]", "els => els.map(e => e.textContent)")


def test_the_unit_toggle_changes_every_number_and_is_remembered(coach_page, captured) -> None:
    page = coach_page
    base = page.url.split("#")[0]
    serve, session = captured["serve"]["id"], captured["serve"]["session_id"]
    for where, ready in ((f"#/serve/{serve}", "[data-testid=pre_bounce-spin]"),
                         ("#/history", "#serves tbody tr"),
                         (f"#/summary/{session}", "[data-testid=summary-row]")):
        page.goto(base + where)
        page.wait_for_selector(ready)
        assert page.input_value("#unit") == "rps"
        rps = _spin_texts(page)
        page.select_option("#unit", "rpm")
        # the page is drawn again: wait for the new drawing, not the old one
        page.wait_for_function("t => document.querySelector('[data-spin]')?.textContent !== t",
                               arg=rps[0])
        page.wait_for_selector(ready)
        rpm = _spin_texts(page)
        page.select_option("#unit", "rps")
        page.wait_for_function("t => document.querySelector('[data-spin]')?.textContent === t",
                               arg=rps[0])
        assert len(rps) == len(rpm) >= 2, (where, rps, rpm)
        for a, b in zip(rps, rpm, strict=True):
            if a.strip() in ("–", ""):
                continue
            assert a != b, (where, a, b)
            x = float(a.split()[0].split("±")[0].replace("rps", ""))
            y = float(b.split()[0].split("±")[0].replace("rpm", ""))
            assert abs(y - 60 * x) <= 10 + 0.001 * abs(60 * x), (where, a, b)
    page.select_option("#unit", "rpm")
    page.wait_for_function("t => document.querySelector('[data-spin]')?.textContent !== t",
                           arg=rps[0])
    page.reload()
    page.wait_for_selector("[data-testid=summary-row]")
    assert page.input_value("#unit") == "rpm"  # remembered
    assert "rpm" in page.inner_text("table.summary thead")
    page.select_option("#unit", "rps")
    page.wait_for_function("t => document.querySelector('[data-spin]')?.textContent === t",
                           arg=rps[0])


def test_the_session_summary_shows_the_apis_numbers(coach_page, captured, server) -> None:
    page = coach_page
    sid = captured["serve"]["session_id"]
    page.goto(page.url.split("#")[0] + f"#/summary/{sid}")
    page.wait_for_selector("[data-testid=summary-row]")
    api = httpx.get(f"{server.url}/api/sessions/{sid}/summary", headers=server.h).json()
    row = page.locator("table.summary").first.locator("tbody tr").first
    cells = row.locator("td").all_inner_texts()
    g = api["settings"][0]
    assert row.locator("th").inner_text() == f"top {g['top']:.1f} / bottom {g['bottom']:.1f} · 0°"
    assert int(cells[0]) == g["serves"]
    assert float(cells[1].split("±")[0]) == pytest.approx(g["pre_bounce"]["rps_mean"], abs=0.05)
    # The page reads the clock to the quarter hour (format.js clockText, JS
    # rounding half up); the API gives it to the minute.
    quarters = math.floor(g["pre_bounce"]["clock_mean_deg"] / 7.5 + 0.5) % 48
    h, m = divmod(quarters * 15, 60)
    assert cells[2].startswith(f"{h or 12}:{m:02d}"), (cells[2], g["pre_bounce"]["clock_mean"])
    assert float(cells[4].split("±")[0]) == pytest.approx(g["post_bounce"]["rps_mean"], abs=0.05)
    assert "Tuesday squad" in page.inner_text("h1")
    shot(page, "summary")
    # the printed report: the page's numbers without the navigation and buttons
    page.emulate_media(media="print")
    assert not page.is_visible("header") and not page.is_visible("#sum-csv")
    assert page.is_visible("table.summary")
    page.pdf(path=str(ARTIFACTS / "summary-print.pdf"))
    page.emulate_media(media="screen")


def test_pages_that_do_not_exist_say_so_in_words(coach_page) -> None:
    page = coach_page
    base = page.url.split("#")[0]
    page.goto(base + "#/serve/abc")
    page.wait_for_selector("[data-testid=not-found]")
    text = page.inner_text("[data-testid=not-found]")
    assert "not a serve number" in text and "Input should" not in text, text
    # (each page replaces the last one's not-found panel: wait for its own words)
    page.goto(base + "#/serve/99999")
    page.wait_for_selector("[data-testid=not-found]:has-text('#99999')")
    assert "no serve #99999" in page.inner_text("[data-testid=not-found]")
    page.goto(base + "#/nonsense")
    page.wait_for_selector("[data-testid=not-found]:has-text('nonsense')")
    assert "no page “nonsense”" in page.inner_text("[data-testid=not-found]")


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


def test_calibration_page_plots_the_coachs_own_serves(coach_page, captured, server) -> None:
    page = coach_page
    page.goto(page.url.split("#")[0] + "#/calibration")
    page.wait_for_selector("#fit-pre:has-text('R²')")
    # one serve of this machine so far: the curve is the reference's, the point is ours
    assert "30 reference settings" in page.inner_text("#fit-pre")
    own = page.evaluate("""() => window.Chart.getChart(document.querySelector('#chart-pre'))
        .data.datasets.find(d => d.label === "this machine's serves").data""")
    s = httpx.get(f"{server.url}/api/serves/{captured['serve']['id']}", headers=server.h).json()
    seg = s["result"]["segments"]["pre_bounce"]
    sign = -1 if seg["topspin_rps"] < 0 else 1
    assert own == [{"x": s["top"] - s["bottom"], "y": pytest.approx(sign * seg["spin_rps"])}]
    page.fill("#plan input[name=rps]", "60")
    page.click("#plan button[type=submit]")
    page.wait_for_selector("#plans table")
    assert "reaches about" in page.inner_text("#plans")
    page.select_option("#plan select[name=spin_type]", "backspin")
    page.fill("#plan input[name=rps]", "200")
    page.click("#plan button[type=submit]")
    page.wait_for_selector("[data-testid=plan-refused]")
    assert "reaches about" in page.inner_text("[data-testid=plan-refused]")
    shot(page, "calibration")


def test_players_page_keeps_names_tidy_and_creates_logins(coach_page, server) -> None:
    page = coach_page
    page.goto(page.url.split("#")[0] + "#/players")
    page.wait_for_selector("#player-form")
    page.fill("#player-form input[name=name]", "  Chen   Li ")
    page.click("#player-form button[type=submit]")
    page.wait_for_function("document.querySelector('#player-msg').textContent.includes('added')")
    assert "Chen Li" in page.inner_text("table")
    page.fill("#player-form input[name=name]", "chen li")
    page.click("#player-form button[type=submit]")
    page.wait_for_selector("#add-anyway")
    assert "exists already" in page.inner_text("#player-msg")
    page.fill("#user-form input[name=username]", "chenli")
    page.fill("#user-form input[name=password]", "chen-pass-12")
    page.select_option("#user-form select[name=player_id]", label="Chen Li")
    page.click("#user-form button[type=submit]")
    page.wait_for_function("document.querySelector('#user-msg').textContent.includes('created')")
    r = httpx.post(server.url + "/api/auth/login",
                   json={"username": "chenli", "password": "chen-pass-12"})
    assert r.status_code == 200 and r.json()["role"] == "player"
    names = [p["name"] for p in httpx.get(server.url + "/api/players", headers=server.h).json()]
    assert names.count("Chen Li") == 1
    shot(page, "players")


AXE = Path(__file__).resolve().parents[1] / "frontend" / "node_modules" / "axe-core" / "axe.min.js"
PAGES = ["capture", "live", "serve/{serve}", "history", "summary/{session}", "calibration",
         "players", "rig", "serve/abc"]
SIZES = [(1366, 900), (1024, 768), (800, 1280)]


def _axe(page) -> tuple[list, int]:
    page.add_script_tag(path=str(AXE))
    out = page.evaluate("""async () => { const r = await axe.run(document);
        return [r.violations.filter(v => ['serious', 'critical'].includes(v.impact))
                 .map(v => [v.id, v.impact, v.nodes.map(n => n.target.join(' ')).slice(0, 3)]),
                r.passes.length]; }""")
    return out[0], out[1]


def test_axe_finds_no_serious_violation_on_any_page(browser, captured, server) -> None:
    assert AXE.is_file(), "axe-core is missing: make setup (npm ci in frontend/)"
    ctx = browser.new_context(viewport={"width": 1366, "height": 900})
    page = ctx.new_page()
    page.goto(server.url + "/")
    bad, passes = _axe(page)
    assert not bad and passes > 5, (bad, passes)  # the login page
    # axe does find what it looks for: an image without text is critical
    page.evaluate("document.body.insertAdjacentHTML('beforeend', '<img src=\"x.png\">')")
    assert any(v[0] == "image-alt" for v in _axe(page)[0])
    log_in(page, server.url)
    found = {}
    for name in PAGES:
        where = name.format(serve=captured["serve"]["id"], session=captured["serve"]["session_id"])
        page.goto(server.url + "/#/" + where)
        page.wait_for_selector("main h1")
        page.wait_for_timeout(500)
        bad, passes = _axe(page)
        assert passes > 5, where
        if bad:
            found[where] = bad
    ctx.close()
    assert not found, found


def test_every_page_at_three_sizes_is_screenshotted_and_keeps_the_result_in_view(
        browser, captured, server) -> None:
    for w, h in SIZES:
        ctx = browser.new_context(viewport={"width": w, "height": h})
        page = ctx.new_page()
        log_in(page, server.url)
        for name in PAGES:
            where = name.format(serve=captured["serve"]["id"],
                                session=captured["serve"]["session_id"])
            page.goto(server.url + "/#/" + where)
            page.wait_for_selector("main h1")
            page.wait_for_timeout(1500 if where.startswith("serve/") else 400)
            page.screenshot(path=str(ARTIFACTS / f"{w}x{h}-{where.replace('/', '-')}.png"))
            # nothing spills sideways out of the page
            over = page.evaluate("document.documentElement.scrollWidth - window.innerWidth")
            assert over <= 1, (w, h, where, over)
            if where == "history":  # the Status column is in view, not cut off
                box = page.locator("#serves th[data-k=status]").bounding_box()
                assert box and box["x"] + box["width"] <= w, (w, box)
        # the serve's spin reading is above the fold on the serve page, on a
        # 1366 × 768 and a 1024 × 768 laptop and in portrait
        page.set_viewport_size({"width": w, "height": min(h, 768) if w > 800 else h})
        page.goto(server.url + f"/#/serve/{captured['serve']['id']}")
        el = page.wait_for_selector("[data-testid=pre_bounce-spin]")
        box = el.bounding_box()
        assert box and box["y"] + box["height"] <= min(h, 768), (w, h, box)
        ctx.close()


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


def test_compare_overlays_two_serves_in_their_colours_with_a_legend(coach_page, captured,
                                                                    server, short_capture) -> None:
    # A second measured serve: the suite's short simulated capture, imported
    # into a session of no machine (the calibration and summary tests are done).
    data = Path(captured["serve"]["capture_dir"]).parents[2]
    shutil.copytree(short_capture[0], data / "imports" / "again")
    sid = httpx.post(f"{server.url}/api/sessions", headers=server.h,
                     json={"name": "compare"}).json()["id"]
    r = httpx.post(f"{server.url}/api/serves/import", headers=server.h,
                   json={"session_id": sid, "path": "again"})
    assert r.status_code == 202, r.text
    page = coach_page
    page.goto(page.url.split("#")[0] + "#/history")
    # the imported serve shows as being measured, then its numbers arrive by themselves
    page.wait_for_selector("#serves tbody tr:nth-child(2)")
    page.wait_for_function("""() => [...document.querySelectorAll('#serves tbody tr')]
        .every(tr => tr.lastElementChild.textContent === 'done')""", timeout=TIMEOUT_MS)
    for box in page.locator("#serves tbody input[type=checkbox]").all():
        box.check()
    page.click("#compare")
    page.wait_for_selector("#comparison .legend li:nth-child(2)")
    colours = page.eval_on_selector_all(
        "#comparison .legend .swatch", "els => els.map(e => getComputedStyle(e).backgroundColor)")
    assert len(colours) == 2 and colours[0] != colours[1], colours
    page.wait_for_selector("#cmp-view iframe")
    # the flights are drawn once both serves' result.json have arrived
    page.wait_for_function("() => window.Chart.getChart(document.querySelector('#cmp-top'))"
                           "?.data.datasets.filter(d => d.label.startsWith('#')).length === 2")
    flights = page.evaluate("""() => window.Chart.getChart(document.querySelector('#cmp-top'))
        .data.datasets.filter(d => d.label.startsWith('#'))
        .map(d => [d.borderColor, d.data.length])""")
    assert len(flights) == 2 and all(n > 20 for _, n in flights), flights
    shot(page, "compare")


def test_live_mode_measures_each_ball_fired_and_shows_it_as_a_tile(coach_page, captured,
                                                                   server) -> None:
    """Arm the rig once from the Live page: the simulated machine fires a ball,
    the worker finds it in the stream, and its reading appears as a big tile
    with no button pressed — the number the API stored, in the unit chosen."""
    page = coach_page
    sid = httpx.post(f"{server.url}/api/sessions", headers=server.h,
                     json={"name": "live drill"}).json()["id"]
    page.goto(page.url.split("#")[0] + "#/live")
    page.wait_for_selector("#arm")
    page.select_option("#live-session", str(sid))
    page.wait_for_selector("#tiles:has-text('No serves in this session yet')")
    page.fill("#live-top", "7")
    page.fill("#live-bottom", "4")
    page.click("#arm")
    page.wait_for_selector("#disarm:not([hidden])")
    page.wait_for_selector("#live-state:has-text('each one is measured as it lands')",
                           timeout=60_000)
    tile = page.wait_for_selector("[data-testid=live-rate]", timeout=TIMEOUT_MS)
    shot(page, "live")
    shown = float(tile.inner_text().split()[0])
    counts = page.inner_text("[data-testid=live-counts]")
    assert counts.split()[0] != "0" and "found" in counts, counts
    page.click("#disarm")
    page.wait_for_selector("#live-state:has-text('Disarm')")
    serves = httpx.get(f"{server.url}/api/serves?session_id={sid}", headers=server.h
                       ).json()["items"]
    done = [s for s in serves if s["status"] == "done"]
    assert done and done[-1]["source"] == "live-simulated", serves
    seg = done[-1]["result"]["segments"]["pre_bounce"]
    if seg["spin_rps"] is None:
        seg = done[-1]["result"]["segments"]["post_bounce"]
    unit = page.input_value("#unit")
    want = seg["spin_rps"] * (60 if unit == "rpm" else 1)
    assert abs(shown - want) <= (1 if unit == "rpm" else 0.1), (shown, want, unit)


def test_a_station_made_on_the_page_uploads_and_its_table_shows_in_the_history(
        coach_page, captured, server, tiny_capture) -> None:
    """A coach adds a capture station on the records page and sees its key once;
    that key uploads a recording through the station API; the history then
    shows a Table column (absent while no serve came from a station) naming it.
    Revoking it on the page makes the key useless."""
    import hashlib
    import io
    import zipfile

    page = coach_page
    page.goto(page.url.split("#")[0] + "#/history")
    page.wait_for_selector("#serves tbody tr")
    assert not page.is_visible("#serves th[data-k=station]")
    page.goto(page.url.split("#")[0] + "#/players")
    page.wait_for_selector("#station-form")
    rig = httpx.post(f"{server.url}/api/rigs", headers=server.h, json={
        "name": "table 9 rig", "rig": json.loads((tiny_capture / "rig.json").read_text())})
    assert rig.status_code in (200, 201), rig.text
    page.reload()
    page.wait_for_selector("#station-form")
    page.fill("#station-form input[name=name]", "table 9")
    page.select_option("#station-form select[name=rig_id]", label="table 9 rig v1")
    page.click("#station-form button[type=submit]")
    page.wait_for_selector("#station-key")
    key = page.inner_text("#station-key")
    assert key.startswith("sst_") and "shown only now" in page.inner_text("#station-msg")
    assert "table 9" in page.inner_text("#stations")
    cap = tiny_capture
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
        for p in sorted(cap.rglob("*")):
            if p.is_file():
                zf.write(p, str(p.relative_to(cap)))
    data = buf.getvalue()
    k = {"X-Station-Key": key}
    r = httpx.post(f"{server.url}/api/station/uploads", headers=k, json={
        "upload_id": "dash-0001", "size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    assert r.status_code == 200, r.text
    step = 32 << 20
    for off in range(0, len(data), step):
        r = httpx.put(f"{server.url}/api/station/uploads/dash-0001?offset={off}", headers=k,
                      content=data[off:off + step], timeout=120)
        assert r.status_code == 200, r.text
    r = httpx.post(f"{server.url}/api/station/uploads/dash-0001/finish", headers=k, timeout=120)
    assert r.status_code == 202, r.text
    page.goto(page.url.split("#")[0] + "#/history")
    page.wait_for_selector("#serves th[data-k=station]", state="visible")
    assert "table 9 table 9 rig v1" in page.inner_text("#serves tbody")  # the table and its rig
    shot(page, "history-stations")
    page.goto(page.url.split("#")[0] + "#/players")
    page.wait_for_selector("[data-revoke-station]")
    page.click("[data-revoke-station]")
    page.wait_for_selector("#stations:has-text('revoked')")
    assert httpx.get(f"{server.url}/api/station", headers=k).status_code == 401
