"""The operator's workbench in a real headless Chromium against `nudge serve`: the parts
map (rectangle selection, palette, undo and redo), labelling from the consensus, the
timeline, two operators on one session, and the recognition bars."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

ADMIN = "workbench-admin-token"
CLI = [sys.executable, "-c", "import sys; from server.cli import main; sys.exit(main())"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    base: str
    tokens: dict[str, str]  # operator name -> token ("admin" is NUDGE_OPERATOR_TOKEN)

    def auth(self, who: str = "admin") -> dict[str, str]:
        return {"Authorization": f"Bearer {self.tokens[who]}"}

    def url(self, sid: str, who: str = "admin") -> str:
        return f"{self.base}/?token={self.tokens[who]}&session={sid}"

    def get(self, path: str, **params: object) -> object:
        r = httpx.get(f"{self.base}{path}", params=params, timeout=60)
        assert r.status_code == 200, r.text
        return r.json()


@pytest.fixture()
def server(tmp_path: Path) -> Iterator[Server]:
    db = tmp_path / "workbench.db"
    tokens = {"admin": ADMIN}
    for name in ("alice", "bob"):
        out = subprocess.run([*CLI, "operators", "add", name, "--db", str(db)],
                             capture_output=True, text=True, check=True)
        tokens[name] = out.stdout.strip().splitlines()[-1]
    port, vport = free_port(), free_port()
    env = {**os.environ, "NUDGE_DEFAULT_SESSION": "false", "NUDGE_OPERATOR_TOKEN": ADMIN, "NUDGE_SAMPLES": "60"}
    proc = subprocess.Popen(
        [*CLI, "serve", "--port", str(port), "--viser-port", str(vport), "--db", str(db),
         "--robot", "synthetic", "--seed", "2"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            try:
                if httpx.get(f"{base}/api/config", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "nudge serve did not start"
            time.sleep(0.2)
        yield Server(base, tokens)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def open_proposal(srv: Server, sid: str) -> dict:
    """The session's open proposal for its current state (waits while it is computed)."""
    deadline = time.monotonic() + 60
    while True:
        n = srv.get(f"/api/sessions/{sid}")["n_steps"]
        r = httpx.get(f"{srv.base}/api/sessions/{sid}/proposal", timeout=60)
        if r.status_code == 200 and r.json()["status"] == "open" and r.json()["made_at_step"] == n:
            return r.json()
        assert time.monotonic() < deadline, r.text
        time.sleep(0.2)


def session_with_steps(srv: Server, approvals: int, kind: str = "segmentation", seed: int = 2) -> str:
    r = httpx.post(f"{srv.base}/api/sessions", json={"kind": kind, "seed": seed}, headers=srv.auth(), timeout=60)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    for _ in range(approvals):
        p = open_proposal(srv, sid)
        r = httpx.post(f"{srv.base}/api/sessions/{sid}/proposal/approve",
                       json={"proposal_id": p["proposal_id"]}, headers=srv.auth(), timeout=120)
        assert r.status_code == 200, r.text
    return sid


def wait_labels(srv: Server, sid: str, want: dict) -> dict:
    deadline = time.monotonic() + 20
    while True:
        gt = srv.get(f"/api/sessions/{sid}/ground-truth")
        if gt["labels"] == want:
            return gt
        assert time.monotonic() < deadline, (gt, want)
        time.sleep(0.1)


def text_is(page, selector: str, text: str, timeout: int = 20_000) -> None:
    page.wait_for_function(
        "([s, t]) => { const e = document.querySelector(s); return !!e && e.textContent.trim() === t; }",
        arg=[selector, text], timeout=timeout)


def open_page(browser, url: str):
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_selector("#proposal-part", timeout=60_000)
    return page, errors


def map_centres(page) -> dict[int, tuple[float, float]]:
    """Each part's circle centre on the map, in page pixels."""
    out = {}
    for g in page.locator("#parts-map g.part").all():
        box = g.locator("circle.body").bounding_box()
        assert box is not None
        out[int(g.get_attribute("data-part"))] = (box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    return out


def three_boxable_parts(centres: dict[int, tuple[float, float]]) -> tuple[list[int], tuple[float, float, float, float]]:
    """Three parts that a rectangle can enclose alone, and that rectangle (x0, y0, x1, y1)."""
    for x, y in centres.values():
        near = sorted(centres, key=lambda q: (centres[q][0] - x) ** 2 + (centres[q][1] - y) ** 2)[:3]
        xs = [centres[q][0] for q in near]
        ys = [centres[q][1] for q in near]
        box = (min(xs) - 4, min(ys) - 4, max(xs) + 4, max(ys) + 4)
        inside = [q for q, (u, v) in centres.items() if box[0] <= u <= box[2] and box[1] <= v <= box[3]]
        if sorted(inside) == sorted(near):
            return sorted(near), box
    raise AssertionError("no three parts can be boxed alone")


def quality_text(srv: Server, sid: str) -> str:
    q = srv.get(f"/api/sessions/{sid}/quality")
    known = [v for v in q["fowlkes_mallows"] if v is not None]
    if not known:
        return "label two parts to see quality"
    return f"Fowlkes-Mallows after {len(known) - 1} pushes: {known[-1]:.3f}"


def test_rectangle_select_label_undo_redo(server: Server, browser) -> None:
    sid = session_with_steps(server, 2)
    n = server.get(f"/api/sessions/{sid}")["n_parts"]
    page, errors = open_page(browser, server.url(sid))
    page.wait_for_function(f"document.querySelectorAll('#parts-map g.part').length === {n}", timeout=20_000)
    text_is(page, "#unlabelled", str(n))
    assert page.locator("#parts-map g.part.unlabelled").count() == n
    assert page.locator("#undo").is_disabled() and page.locator("#redo").is_disabled()

    # a rectangle drag on the map selects exactly the parts inside it
    parts, (x0, y0, x1, y1) = three_boxable_parts(map_centres(page))
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=4)
    page.mouse.move(x1, y1, steps=4)
    page.mouse.up()
    text_is(page, "#selected-part", ", ".join(map(str, parts)))
    assert page.locator("#parts-map g.part.selected").count() == 3

    # "new object" labels the selection: one act, counts and quality follow
    page.click("#label-new")
    want = {str(p): 0 for p in parts}
    wait_labels(server, sid, want)
    text_is(page, "#unlabelled", str(n - 3))
    text_is(page, "#palette .swatch[data-label='0'] .count", "3")
    labelled_text = quality_text(server, sid)
    assert labelled_text.startswith("Fowlkes-Mallows")
    text_is(page, "#quality-text", labelled_text)
    text_is(page, "#undo", "Undo (1)")
    for p in parts:
        assert "unlabelled" not in (page.locator(f"#parts-map g.part[data-part='{p}']").get_attribute("class") or "")
    page.keyboard.press("Escape")  # end painting with the new label

    # undo: the three are unlabelled again, and quality has nothing to score
    page.click("#undo")
    wait_labels(server, sid, {})
    text_is(page, "#unlabelled", str(n))
    text_is(page, "#palette .swatch[data-label='0'] .count", "0")
    text_is(page, "#quality-text", "label two parts to see quality")
    assert page.locator("#undo").is_disabled()
    text_is(page, "#redo", "Redo (1)")

    # redo (the keyboard's y): the labels and their quality come back
    page.keyboard.press("y")
    wait_labels(server, sid, want)
    text_is(page, "#unlabelled", str(n - 3))
    text_is(page, "#quality-text", labelled_text)
    assert page.locator("#redo").is_disabled()
    assert not errors, errors


def test_start_from_consensus_then_correct_one_part(server: Server, browser) -> None:
    sid = session_with_steps(server, 2)
    n = server.get(f"/api/sessions/{sid}")["n_parts"]
    page, errors = open_page(browser, server.url(sid))
    page.wait_for_function(f"document.querySelectorAll('#parts-map g.part').length === {n}", timeout=20_000)
    page.click("#label-from-consensus")
    text_is(page, "#unlabelled", "0")
    consensus = {str(p["id"]): p["consensus"] for p in server.get(f"/api/sessions/{sid}/parts")["parts"]}
    gt = wait_labels(server, sid, consensus)
    assert gt["undo"] == 1
    assert page.locator("#parts-map g.part.unlabelled").count() == 0

    # correct one part: click it on the map, then "o" gives it a new object's label
    part = 1
    new = max(consensus.values()) + 1
    page.click(f"#parts-map g.part[data-part='{part}']")
    text_is(page, "#selected-part", str(part))
    page.keyboard.press("o")
    corrected = {**consensus, str(part): new}
    gt = wait_labels(server, sid, corrected)
    assert gt["undo"] == 2
    text_is(page, "#undo", "Undo (2)")
    page.wait_for_selector(f"#parts-list .part[data-part='{part}']:has-text('{part}: {new}')")
    text_is(page, f"#palette .swatch[data-label='{new}'] .count", "1")

    # ctrl+z undoes the correction only
    page.keyboard.press("Escape")
    page.keyboard.press("Control+z")
    wait_labels(server, sid, consensus)
    text_is(page, "#undo", "Undo (1)")
    assert not errors, errors


def test_timeline_shows_an_earlier_step_and_branches_from_it(server: Server, browser) -> None:
    sid = session_with_steps(server, 3)
    page, errors = open_page(browser, server.url(sid))
    text_is(page, "#timeline-at", "live · 3 pushes")
    n = server.get(f"/api/sessions/{sid}")["n_parts"]
    page.wait_for_function(f"document.querySelectorAll('#parts-map g.part').length === {n}", timeout=20_000)

    # scrub back to step 1: the 3-D view is asked for it, the map shows that step's consensus
    with page.expect_request(lambda r: r.url.endswith("/api/viewer") and r.method == "PUT"
                             and '"at":1' in (r.post_data or "")):
        page.fill("#timeline", "1")
    text_is(page, "#timeline-at", "step 1 of 3")
    past = server.get(f"/api/sessions/{sid}/belief", at=1)
    page.wait_for_function("document.getElementById('timeline-info').textContent.startsWith('step 1')")
    info = page.locator("#timeline-info").inner_text()
    assert f"proposed: push part {past['proposal']['part']}" in info
    assert f"taken: push part {past['step']['action']}" in info
    assert page.locator("#colouring").input_value() == "consensus"
    fills = page.eval_on_selector_all(
        "#parts-map g.part", "gs => gs.map(g => [Number(g.dataset.part), g.querySelector('circle.body').getAttribute('fill')])")
    by_part = dict(fills)
    assert len(by_part) == past["n_parts"]
    # parts of one consensus object share a colour, parts of two objects do not
    for i in by_part:
        for j in by_part:
            same = past["consensus"][i] == past["consensus"][j]
            assert (by_part[i] == by_part[j]) == same, (i, j, past["consensus"])

    # branch from step 1: a new session, opened on the page, that remembers where it came from
    page.click("#branch")
    page.wait_for_function(f"document.getElementById('session-select').value !== '{sid}'", timeout=60_000)
    new = page.locator("#session-select").input_value()
    assert server.get(f"/api/sessions/{new}")["branched_from"] == {"session": sid, "at": 1}
    text_is(page, "#timeline-at", "live · 1 push", timeout=60_000)

    # back on the original, "live" leaves the past and tells the 3-D view so
    page.select_option("#session-select", sid)
    text_is(page, "#timeline-at", "live · 3 pushes")
    page.fill("#timeline", "2")
    text_is(page, "#timeline-at", "step 2 of 3")
    with page.expect_request(lambda r: r.url.endswith("/api/viewer") and r.method == "PUT"
                             and '"at"' not in (r.post_data or "")):
        page.click("#timeline-live")
    text_is(page, "#timeline-at", "live · 3 pushes")
    assert not errors, errors


def test_two_operators_one_approves_the_other_is_refused(server: Server, browser) -> None:
    sid = session_with_steps(server, 0)
    first = open_proposal(server, sid)
    size = {"width": 1500, "height": 950}
    ctx_a, ctx_b = browser.new_context(viewport=size), browser.new_context(viewport=size)
    try:
        page_a, page_b = ctx_a.new_page(), ctx_b.new_page()
        # bob's page: its WebSocket news can be held back, as on a slow network
        held: dict = {"on": False, "queue": [], "ws": None}

        def route(ws) -> None:
            upstream = ws.connect_to_server()
            held["ws"] = ws

            def from_server(message) -> None:
                if held["on"]:
                    held["queue"].append(message)
                else:
                    ws.send(message)

            upstream.on_message(from_server)

        page_b.route_web_socket(re.compile(r".*/api/sessions/[0-9a-f]+/events.*"), route)
        for page, who in ((page_a, "alice"), (page_b, "bob")):
            page.goto(server.url(sid, who))
            page.wait_for_selector("#proposal-part", timeout=60_000)
            text_is(page, "#whoami", f"you: {who}")
        text_is(page_b, "#proposal-part", str(first["target"]["part"]))

        held["on"] = True
        page_a.click("#approve")
        text_is(page_a, "#step-count", "1", timeout=60_000)
        # bob still sees the proposal alice used: his approval is refused and shown
        assert page_b.locator("#approve").is_enabled()
        page_b.click("#approve")
        page_b.wait_for_function("document.getElementById('error').textContent.includes('409')", timeout=20_000)
        assert "already" in page_b.locator("#error").inner_text()
        assert len(server.get(f"/api/sessions/{sid}/steps")) == 1

        # the news arrives: bob's page shows the step and who did it
        # in order: news that comes while the held back is sent waits its turn
        while held["queue"]:
            held["ws"].send(held["queue"].pop(0))
        held["on"] = False
        while held["queue"]:
            held["ws"].send(held["queue"].pop(0))
        text_is(page_b, "#step-count", "1", timeout=20_000)
        page_b.wait_for_selector("#audit li[data-act='approve'] .who:has-text('alice')", timeout=20_000)
        # bob's refused try is in the trail too, marked; the last act that took effect is alice's
        page_b.wait_for_selector("#audit li.refused[data-act='approve'] .who:has-text('bob')")
        assert page_b.locator("#last-act").inner_text().startswith("last act: alice approve")
        page_b.wait_for_selector("#step-log li:has-text('alice')")
        audit = server.get(f"/api/sessions/{sid}/audit")
        approvals = [(e["operator"], e["proposal_id"], (e["detail"] or {}).get("refused"))
                     for e in audit if e["act"] == "approve"]
        assert approvals == [("alice", first["proposal_id"], None), ("bob", first["proposal_id"], 409)]
    finally:
        ctx_a.close()
        ctx_b.close()


def bars(page) -> dict[str, str]:
    return dict(page.eval_on_selector_all(
        "#prob-bars .bar-row", "rows => rows.map(r => [r.dataset.object, r.querySelector('.val').textContent])"))


def test_recognition_probability_bars_and_knn_guess(server: Server, browser) -> None:
    sid = session_with_steps(server, 2, kind="recognition", seed=3)
    page, errors = open_page(browser, server.url(sid))
    now = server.get(f"/api/sessions/{sid}/belief")
    want = {o: f"{p:.2f}" for o, p in zip(now["objects"], now["probabilities"], strict=True)}
    page.wait_for_function(f"document.querySelectorAll('#prob-bars .bar-row').length === {len(want)}", timeout=30_000)
    page.wait_for_function("document.getElementById('recognition-at').textContent === 'after 2 rotations'")
    assert bars(page) == want
    assert page.locator("#recognition-card").is_visible() and not page.locator("#parts-map").is_visible()
    # the wording is of rotations
    assert page.locator("#step-log li").first.inner_text().startswith("rotation to")
    assert "H = " in page.locator("#step-log li").first.inner_text()
    assert page.locator("#approve").inner_text() == "Approve rotation"
    text_is(page, "#timeline-at", "live · 2 rotations")
    # labelled: the true object is marked
    page.click("#label-from-scene")
    truth = None
    deadline = time.monotonic() + 20
    while truth is None and time.monotonic() < deadline:
        truth = server.get(f"/api/sessions/{sid}/ground-truth")["object"]
        time.sleep(0.1)
    page.wait_for_selector(f"#prob-bars .bar-row.true[data-object='{truth}']")

    # a record with the kNN baseline's guesses: the guess stands beside the bars
    objects = ["mug", "bottle", "box"]
    record = {
        "format": "nudge.recognition-record/1",
        "objects": objects,
        "iterations": [
            {"viewpoint": [90.0, 0.0], "probabilities": [0.4, 0.35, 0.25], "entropy": 1.08,
             "knn": {"object": "bottle", "probability": 0.52}},
            {"viewpoint": [30.0, 90.0], "probabilities": [0.8, 0.15, 0.05], "entropy": 0.61,
             "knn": {"object": "mug", "probability": 0.61}},
        ],
        "ground_truth": "mug",
    }
    r = httpx.post(f"{server.base}/api/sessions/import", json=record, headers=server.auth(), timeout=60)
    assert r.status_code == 201, r.text
    imported = r.json()["id"]
    page.goto(server.url(imported))
    page.wait_for_selector("#prob-bars .bar-row.knn[data-object='mug']", timeout=30_000)
    assert bars(page) == {"mug": "0.80", "bottle": "0.15", "box": "0.05"}
    assert page.locator("#knn-guess b").inner_text() == "mug"
    assert page.locator("#prob-bars .bar-row.true").get_attribute("data-object") == "mug"
    # back on the timeline: the first look's belief and guess
    page.fill("#timeline", "0")
    page.wait_for_selector("#prob-bars .bar-row.knn[data-object='bottle']", timeout=20_000)
    assert bars(page) == {"mug": "0.40", "bottle": "0.35", "box": "0.25"}
    assert not errors, errors


def test_a_new_session_on_an_uploaded_scene_from_the_page(server: Server, browser) -> None:
    scene = {"format": "nudge.scene/1", "name": "duck-and-mug",
             "objects": [{"catalogue": "mug", "x": 0.50, "y": 0.10},
                         {"urdf": "duck_vhacd.urdf", "x": 0.58, "y": -0.05, "yaw": 1.1}]}
    r = httpx.post(f"{server.base}/api/scenes", json=scene, headers=server.auth("alice"), timeout=60)
    assert r.status_code == 201, r.text
    sid = session_with_steps(server, 0)
    page, errors = open_page(browser, server.url(sid))
    options = page.locator("#new-scene option").all_inner_texts()
    assert "duck-and-mug (uploaded)" in options and "cluster4" in options
    page.select_option("#new-scene", "duck-and-mug")
    before = {s["id"] for s in server.get("/api/sessions")}
    page.click("#new-session")
    deadline = time.monotonic() + 30
    while not ({s["id"] for s in server.get("/api/sessions")} - before):
        assert time.monotonic() < deadline, "no session was made"
        time.sleep(0.2)
    new = next(s for s in server.get("/api/sessions") if s["id"] not in before)
    assert new["scene"] == "duck-and-mug" and new["kind"] == "segmentation"
    assert not errors, errors


def test_a_finished_recognition_says_why_in_the_proposal_card_not_as_an_error(server: Server, browser) -> None:
    sid = session_with_steps(server, 1, kind="recognition", seed=2)
    r = httpx.get(f"{server.base}/api/sessions/{sid}/proposal", timeout=60)
    assert r.status_code == 409 and "recognised" in r.json()["detail"]  # this seed is done at once
    page = browser.new_page(viewport={"width": 1500, "height": 950})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(server.url(sid))
    page.wait_for_function("document.querySelector('#proposal-body').innerText.includes('recognised')",
                           timeout=30_000)
    assert page.locator("#error").inner_text().strip() == ""
    assert not errors, errors
