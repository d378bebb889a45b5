"""The console's JS modules in real headless Chromium against golden bytes and stubs.

These run against a static copy of ``web/`` (no robot): the binary frame decoder against
frames from ``server.stream.protocol_binary.encode``, the map canvas' palette and in-place tile
updates, and the teleop rules (deadman, fixed rate, stop on release/blur, no resume,
gamepad). The end-to-end console tests against ``serve --sim`` are in test_console_e2e.py.
"""

from __future__ import annotations

import base64
import json
import math
import re
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapping.map_codec import trinary_pixels
from server.http.view3d import edit_spans
from server.maps import palette
from server.stream import protocol
from server.stream.protocol_binary import MapSnapshot, MapTiles, Tile, VideoFrame, encode, scan_from_points
from tests.util import MS, REPO_ROOT

pytestmark = pytest.mark.browser


@pytest.fixture
def page(browser: Any, static_site: str) -> Iterator[Any]:
    ctx = browser.new_context()
    pg = ctx.new_page()
    pg.goto(f"{static_site}/__blank")
    try:
        yield pg
    finally:
        ctx.close()


DECODE = """async (b64) => {
  const { decodeBinary } = await import('/js/wire.js');
  const bin = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
  try {
    const m = await decodeBinary(bin.buffer);
    const plain = (v) => (ArrayBuffer.isView(v) ? Array.from(v) : v);
    const out = {};
    for (const [k, v] of Object.entries(m)) {
      const plainTile = (t) => Object.fromEntries(Object.entries(t).map(([a, b]) => [a, plain(b)]));
      out[k] = Array.isArray(v) ? v.map(plainTile) : plain(v);
    }
    return out;
  } catch (err) {
    return { error: err.constructor.name + ': ' + err.message };
  }
}"""


def decode_in_browser(page: Any, frame: bytes) -> dict[str, Any]:
    result: dict[str, Any] = page.evaluate(DECODE, base64.b64encode(frame).decode())
    return result


def test_video_frame_decodes_with_its_sequence_number(page: Any) -> None:
    m = decode_in_browser(page, encode(VideoFrame(123_456_789, 320, 240, 2, b"\xff\xd8xy", seq=0xBEEF)))
    assert m["type"] == "VideoFrame" and m["stamp_ns"] == 123_456_789
    assert (m["width"], m["height"], m["camera"], m["seq"]) == (320, 240, 2, 0xBEEF)
    assert m["jpeg"] == [0xFF, 0xD8, ord("x"), ord("y")]


def test_snapshot_golden_frame_decodes_to_the_same_cells(page: Any) -> None:
    cells = np.array([[0, 100, -1, 0], [100, 0, 0, -1], [55, 5, 65, 19]], dtype=np.int8)
    frame = encode(MapSnapshot(41, -1.25, 2.5, 0.05, 4, 3, cells.tobytes()))
    m = decode_in_browser(page, frame)
    assert m["type"] == "MapSnapshot" and m["map_version"] == 41
    assert (m["origin_x_m"], m["origin_y_m"], m["resolution_m"]) == (-1.25, 2.5, 0.05)
    assert (m["width"], m["height"]) == (4, 3)
    assert m["cells"] == cells.ravel().tolist()


def test_tiles_and_scan_golden_frames(page: Any) -> None:
    t1 = Tile(0, 0, 0, 0, 2, 2, bytes([0, 100, 0xFF, 50]))
    t2 = Tile(1, 0, 64, 0, 3, 1, bytes([1, 2, 3]))
    m = decode_in_browser(page, encode(MapTiles(7, 0.0, 0.0, 0.1, 67, 2, (t1, t2))))
    assert m["type"] == "MapTiles" and m["map_version"] == 7 and m["width"] == 67
    assert [(t["tile_col"], t["col0"], t["w"], t["h"]) for t in m["tiles"]] == [(0, 0, 2, 2), (1, 64, 3, 1)]
    assert m["tiles"][0]["cells"] == [0, 100, -1, 50] and m["tiles"][1]["cells"] == [1, 2, 3]
    pts = np.array([[1.0, -0.5], [2.25, 3.0]], dtype=np.float32)
    s = decode_in_browser(page, encode(scan_from_points(123456789012345, (1.5, -2.0, 0.75), pts)))
    assert s["type"] == "Scan" and s["stamp_ns"] == 123456789012345 and s["count"] == 2
    assert (s["pose_x_m"], s["pose_y_m"], s["pose_theta_rad"]) == (1.5, -2.0, 0.75)
    assert s["points"] == pts.ravel().tolist()


@pytest.mark.parametrize(
    ("mutate", "error"),
    [
        (lambda f: f[:20], "truncated"),
        (lambda f: bytes([9]) + f[1:], "unknown binary frame kind 9"),
        (lambda f: f[:1] + bytes([2]) + f[2:], "unknown binary format 2"),
        (lambda f: f[:44] + b"\x00garbage", ""),
        (lambda f: f + b"\x00", ""),
    ],
)
def test_bad_frames_are_refused(page: Any, mutate: Any, error: str) -> None:
    frame = encode(MapSnapshot(1, 0.0, 0.0, 0.05, 3, 2, bytes(6)))
    m = decode_in_browser(page, mutate(frame))
    assert "error" in m and error in m["error"]
    bad_tiles = encode(MapTiles(1, 0.0, 0.0, 0.1, 4, 4, (Tile(0, 0, 0, 0, 2, 2, bytes(4)),))) + b"x"
    assert "trailing bytes" in decode_in_browser(page, bad_tiles)["error"]


MAPVIEW = """async ([snap, tiles]) => {
  const { MapView } = await import('/js/mapview.js');
  const { decodeBinary } = await import('/js/wire.js');
  const bin = (b64) => Uint8Array.from(atob(b64), (c) => c.charCodeAt(0)).buffer;
  const canvas = document.createElement('canvas');
  canvas.style.width = '200px'; canvas.style.height = '100px';
  document.body.append(canvas);
  const view = new MapView(canvas);
  view.setSnapshot(await decodeBinary(bin(snap)));
  const grey = () => Array.from(view.offCtx.getImageData(0, 0, view.off.width, view.off.height).data)
    .filter((_, i) => i % 4 === 0);
  const before = grey();
  const ok = view.applyTiles(await decodeBinary(bin(tiles)));
  return { before, after: grey(), ok, repainted: view.repaintedCells, cell: view.cellAt(0.25, 0.05) };
}"""


def test_map_canvas_palette_row_flip_and_in_place_tiles(page: Any) -> None:
    cells = np.array([[0, 100, -1, 0], [100, 0, 0, -1]], dtype=np.int8)  # row 0 = lowest y
    snap = encode(MapSnapshot(1, 0.0, 0.0, 0.1, 4, 2, cells.tobytes()))
    tiles = encode(MapTiles(2, 0.0, 0.0, 0.1, 4, 2, (Tile(0, 0, 2, 0, 2, 1, bytes([100, 100])),)))
    r = page.evaluate(MAPVIEW, [base64.b64encode(snap).decode(), base64.b64encode(tiles).decode()])
    # Canvas row 0 is the map's top row (row 1); the PGM palette 0/205/254.
    assert r["before"] == [0, 254, 254, 205, 254, 0, 205, 254]
    assert r["after"] == [0, 254, 254, 205, 254, 0, 0, 0]
    assert r["ok"] and r["repainted"] == 2 and r["cell"] == 100
    mismatch = encode(MapTiles(3, 0.0, 0.0, 0.1, 8, 2, (Tile(0, 0, 0, 0, 1, 1, bytes([0])),)))
    r2 = page.evaluate(MAPVIEW, [base64.b64encode(snap).decode(), base64.b64encode(mismatch).decode()])
    assert not r2["ok"] and r2["after"] == r2["before"]


def test_palette_thresholds_match_the_pgm_convention(page: Any) -> None:
    values = list(range(-1, 102))
    shades = page.evaluate(
        "async (vs) => { const { cellShade } = await import('/js/mapview.js'); return vs.map(cellShade); }",
        values,
    )
    pgm = trinary_pixels(np.array([values], dtype=np.int16))[0].tolist()
    assert shades == pgm
    assert shades[values.index(20)] == 254 and shades[values.index(21)] == 205  # rint(0.196 * 100)


MARKED = """async ([cells, width, height, spans]) => {
  const { MapView, PALETTE } = await import('/js/mapview.js');
  const canvas = document.createElement('canvas');
  document.body.append(canvas);
  const view = new MapView(canvas);
  view.setSnapshot({ width, height, origin_x_m: 0, origin_y_m: 0, resolution_m: 0.1, map_version: 1,
                     cells: Int8Array.from(cells) });
  const rgb = () => Array.from(view.image.data).filter((_, i) => i % 4 !== 3);
  const plain = rgb();
  view.setMarkEdits(true);
  view.setEdits({ origin_x_m: 0, origin_y_m: 0, resolution_m: 0.1, width, height, spans });
  const marked = rgb();
  const shown = view.editedCellsShown();
  view.setMarkEdits(false);
  return { plain, marked, shown, off: rgb(), palette: PALETTE };
}"""


def test_edit_marks_and_overlay_colours_are_the_3d_views(page: Any) -> None:
    occ = np.array([[0, 100, -1, 10], [100, 0, 0, -1], [55, 5, 65, 20]], dtype=np.int8)
    edited = np.array([[1, 1, 0, 0], [0, 0, 0, 1], [1, 0, 1, 1]], dtype=bool)
    h, w = occ.shape
    r = page.evaluate(MARKED, [occ.ravel().tolist(), w, h, [list(s) for s in edit_spans(edited)]])
    # the browser's canvas bytes are the 3D view's texture bytes, with and without the marks
    assert r["marked"] == palette.cell_rgb(occ, edited).ravel().tolist()
    assert r["plain"] == palette.cell_rgb(occ).ravel().tolist() == r["off"]
    assert r["marked"] != r["plain"] and r["shown"] == int(edited.sum())
    assert r["palette"] == {
        "editTint": list(palette.EDIT_TINT),
        "trail": list(palette.TRAIL_RGB),
        "scan": list(palette.SCAN_RGB),
        "robot": list(palette.ROBOT_RGB),
        "background": list(palette.BACKGROUND_RGB),
    }


# --- teleop rules -------------------------------------------------------------------------

TELEOP_SETUP = """async () => {
  const { Teleop, SEND_HZ } = await import('/js/teleop.js');
  window.sent = [];
  window.canDrive = true;
  window.estops = 0;
  window.tp = new Teleop({
    send: (m) => { window.sent.push({ ...m, t: performance.now() }); return true; },
    canDrive: () => window.canDrive,
    limits: () => ({ linear: 0.4, angular: 1.0 }),
    onEStop: () => { window.estops++; },
  });
  return SEND_HZ;
}"""


WAIT_MS = 3000 * MS * 1000  # Playwright takes milliseconds


def wait_ticks(page: Any, n: int) -> None:
    """Wait for ``n`` more periods of the teleop send loop (no sleeping)."""
    start = page.evaluate("window.tp.ticks")
    page.wait_for_function(f"window.tp.ticks >= {start + n}", timeout=WAIT_MS)


def drives(page: Any) -> list[dict[str, Any]]:
    return [m for m in page.evaluate("window.sent") if m["type"] == "Drive"]


def wait_sent(page: Any, n: int) -> None:
    page.wait_for_function(f"window.sent.length >= {n}", timeout=WAIT_MS)


def presses(page: Any) -> list[dict[str, Any]]:
    return [m for m in drives(page) if m["deadman"]]


def test_keyboard_drives_only_with_the_deadman_at_a_fixed_rate(page: Any) -> None:
    hz = page.evaluate(TELEOP_SETUP)
    assert 10 <= hz <= 20
    page.keyboard.down("KeyW")
    wait_ticks(page, 5)
    assert presses(page) == []  # W without the deadman: nothing but the release stream
    idle = drives(page)
    assert len(idle) >= 4 and all(m["linear_mps"] == 0 and m["angular_radps"] == 0 for m in idle)
    page.keyboard.down("Space")
    page.wait_for_function("window.sent.filter((m) => m.deadman).length >= 8", timeout=WAIT_MS)
    sent = presses(page)
    assert all(m["linear_mps"] == pytest.approx(0.2) for m in sent)
    assert all(m["angular_radps"] == 0 for m in sent)
    gaps = np.diff([m["t"] for m in sent[1:]])  # the first went out on the keydown itself
    assert 1000 / 20 * 0.5 < float(np.median(gaps)) < 1000 / 10 * 1.5
    seqs = [m["seq"] for m in drives(page)]
    assert seqs == sorted(set(seqs))
    page.keyboard.up("Space")
    page.wait_for_function(
        "window.sent.length > 0 && !window.sent[window.sent.length - 1].deadman", timeout=WAIT_MS
    )
    n = len(drives(page))
    wait_ticks(page, 5)
    after = drives(page)[n:]
    # after the release, the release goes on at the fixed rate (the server's re-arm signal)
    assert len(after) >= 4 and all(not m["deadman"] and m["linear_mps"] == 0 for m in after)
    page.keyboard.up("KeyW")


def test_first_command_goes_out_on_the_keydown_and_the_release_on_the_keyup(page: Any) -> None:
    page.evaluate(TELEOP_SETUP)
    page.keyboard.down("KeyW")
    wait_ticks(page, 2)
    for _ in range(5):
        # Dispatch and read in one task: the press must be sent synchronously by the handler.
        first = page.evaluate(
            """() => {
          const n = window.sent.length;
          window.dispatchEvent(new KeyboardEvent('keydown', {code: 'Space'}));
          return window.sent.slice(n);
        }"""
        )
        assert [m["deadman"] for m in first if m["type"] == "Drive"] == [True]
        assert first[0]["linear_mps"] == pytest.approx(0.2)
        released = page.evaluate(
            """() => {
          const n = window.sent.length;
          window.dispatchEvent(new KeyboardEvent('keyup', {code: 'Space'}));
          return window.sent.slice(n);
        }"""
        )
        assert [m["deadman"] for m in released if m["type"] == "Drive"] == [False]
    page.keyboard.up("KeyW")


def test_arm_buttons_are_hold_to_run(page: Any) -> None:
    page.evaluate(TELEOP_SETUP)
    page.evaluate("window.tp.holdArms({type: 'Arms', front_jog: 1}); window.sent = []")
    wait_ticks(page, 5)
    sent = page.evaluate("window.sent")
    arms = [m for m in sent if m["type"] == "Arms"]
    assert len(arms) >= 4 and all(m["front_jog"] == 1 for m in arms)
    # no release goes out while the button is held: it would re-arm under a held button
    assert [m for m in sent if m["type"] == "Drive"] == []
    released = page.evaluate(
        "(() => { const n = window.sent.length; window.tp.releaseArms(); return window.sent.slice(n); })()"
    )
    assert released[0] == {"type": "Arms", "t": released[0]["t"]}  # the arms' release, at once
    assert released[1]["type"] == "Drive" and not released[1]["deadman"]
    sent = page.evaluate(
        "window.tp.holdArms({type: 'Arms', rear_jog: -1}); window.sent = [];"
        " window.dispatchEvent(new Event('blur')); window.sent"
    )
    assert {"type": "Arms"}.items() <= sent[0].items() and len(sent[0]) == 2
    wait_ticks(page, 3)
    assert all(m["type"] == "Drive" for m in page.evaluate("window.sent")[1:])


def test_drive_indicator_shows_the_commanded_speed_and_the_reason(page: Any) -> None:
    page.evaluate("async () => { window.T = await import('/js/teleop.js'); }")
    out = page.evaluate(
        """() => T.describeDrive(
          { deadman: true, source: 'keyboard', linear_mps: 0.25, angular_radps: 0 },
          { left_cmd_mps: 0, right_cmd_mps: 0 },
          { reasons: ['infrared: obstacle ahead'] }, null, 0)"""
    )
    assert out["text"] == "driving (keyboard): asked 0.25 m/s, commanded 0.00 m/s"
    assert out["limited"] == "infrared: obstacle ahead"
    ramp = page.evaluate(
        """() => T.describeDrive(
          { deadman: true, source: 'joystick', linear_mps: 0.4, angular_radps: 0 },
          { left_cmd_mps: 0.1, right_cmd_mps: 0.1 }, { reasons: [] }, null, 0)"""
    )
    assert ramp == {
        "text": "driving (joystick): asked 0.40 m/s, commanded 0.10 m/s",
        "limited": "accelerating (ramp)",
    }
    refused = page.evaluate(
        """() => T.describeDrive(
          { deadman: true, source: 'keyboard', linear_mps: 0.2, angular_radps: 0 },
          { left_cmd_mps: 0, right_cmd_mps: 0 }, { reasons: ['release the deadman'] },
          { reason: 'release the deadman before driving again', t: 900 }, 1000)"""
    )
    assert refused["text"].startswith("held, but refused: release the deadman before driving again")


def test_blur_stops_and_autorepeat_does_not_resume(page: Any) -> None:
    page.evaluate(TELEOP_SETUP)
    page.keyboard.down("Space")
    page.keyboard.down("KeyA")
    wait_sent(page, 3)
    assert drives(page)[-1]["angular_radps"] == pytest.approx(0.5)
    page.evaluate("window.dispatchEvent(new Event('blur'))")
    page.evaluate("window.sent = []")
    # the key is still physically down: its auto-repeat must not re-arm the deadman
    page.evaluate("window.dispatchEvent(new KeyboardEvent('keydown', {code: 'Space', repeat: true}))")
    wait_ticks(page, 5)
    assert all(not m["deadman"] for m in drives(page))
    page.keyboard.up("Space")
    page.keyboard.up("KeyA")


def test_hidden_tab_and_lost_link_stop(page: Any) -> None:
    page.evaluate(TELEOP_SETUP)
    page.keyboard.down("Space")
    page.keyboard.down("KeyW")
    wait_sent(page, 3)
    page.evaluate(
        "Object.defineProperty(document, 'hidden', {value: true, configurable: true});"
        "document.dispatchEvent(new Event('visibilitychange'))"
    )
    assert drives(page)[-1]["deadman"] is False
    page.evaluate("window.sent = []")
    wait_ticks(page, 5)
    assert all(not m["deadman"] for m in drives(page))
    # link lost: the console calls releaseAll and canDrive turns false; nothing is sent
    page.keyboard.up("Space")
    page.keyboard.down("Space")
    wait_sent(page, 2)
    page.evaluate("window.canDrive = false; window.tp.releaseAll('link lost'); window.sent = []")
    page.evaluate("window.canDrive = true")  # reconnected, Space still held
    wait_ticks(page, 5)
    assert all(not m["deadman"] for m in drives(page))
    page.keyboard.up("Space")
    page.keyboard.up("KeyW")


GAMEPAD_STUB = """
window.__pad = { axes: [0, 0, 0, 0], pressed: new Set() };
navigator.getGamepads = () => [{
  id: 'stub pad', index: 0, connected: true, mapping: 'standard', timestamp: performance.now(),
  axes: window.__pad.axes,
  buttons: Array.from({ length: 17 }, (_, i) => {
    const on = window.__pad.pressed.has(i);
    return { pressed: on, value: on ? 1 : 0 };
  }),
}];
"""


def test_stubbed_gamepad_needs_its_deadman_and_has_an_estop(browser: Any, static_site: str) -> None:
    ctx = browser.new_context()
    ctx.add_init_script(GAMEPAD_STUB)
    page = ctx.new_page()
    try:
        page.goto(f"{static_site}/__blank")
        page.evaluate(TELEOP_SETUP)
        page.evaluate("window.__pad.axes[1] = -1.0; window.__pad.axes[0] = 0.05")  # stick forward
        wait_ticks(page, 4)
        assert presses(page) == []  # no deadman: nothing but the release stream
        page.evaluate("window.__pad.pressed.add(4)")
        page.wait_for_function("window.sent.filter((m) => m.deadman).length >= 2", timeout=WAIT_MS)
        d = drives(page)[-1]
        assert d["deadman"] and d["linear_mps"] == pytest.approx(0.2)
        assert d["angular_radps"] == 0  # the stick's 0.05 sideways is inside the deadzone
        page.evaluate("window.__pad.pressed.delete(4)")
        page.wait_for_function("window.sent.length && !window.sent.at(-1).deadman", timeout=WAIT_MS)
        page.evaluate("window.__pad.pressed.add(1)")
        page.wait_for_function("window.estops === 1", timeout=WAIT_MS)
        # a deadman held across a link loss must be let go and pressed again
        page.evaluate("window.__pad.pressed.add(4); window.tp.releaseAll('link lost'); window.sent = []")
        wait_ticks(page, 4)
        assert all(not m["deadman"] for m in drives(page))
        page.evaluate("window.__pad.pressed.delete(4)")
        wait_ticks(page, 2)
        page.evaluate("window.__pad.pressed.add(4)")
        page.wait_for_function("window.sent.some((m) => m.deadman)", timeout=WAIT_MS)
    finally:
        ctx.close()


# --- every server message type has a case ---------------------------------------------------


def test_every_server_message_type_is_handled_by_the_console() -> None:
    js = (REPO_ROOT / "web" / "js" / "main.js").read_text()
    switch = js[js.index("switch (msg.type)") :]
    cases = set(re.findall(r'case "([A-Za-z]+)":', switch))
    assert set(protocol.MESSAGE_TYPES) <= cases, set(protocol.MESSAGE_TYPES) - cases
    assert cases <= set(protocol.MESSAGE_TYPES), "a case for a type the server never sends"
    default = switch[switch.index("default:") :]
    assert default.split("\n")[1].strip().startswith("throw new Error(")


# --- map view geometry and the joystick ----------------------------------------------------

VIEW_SETUP = """async () => {
  const { MapView } = await import('/js/mapview.js');
  const canvas = document.createElement('canvas');
  canvas.style.cssText = 'width: 400px; height: 300px; display: block';
  document.body.append(canvas);
  window.v = new MapView(canvas);
  window.v.resize();
  return [canvas.width, canvas.height];
}"""


def test_view_transform_zoom_about_the_cursor_and_scale_bar(page: Any) -> None:
    w, h = page.evaluate(VIEW_SETUP)
    r = page.evaluate(
        """() => {
      const v = window.v;
      v.centre = { x: 3.0, y: -2.0 }; v.scale = 50;
      const pts = [[3, -2], [0, 0], [-7.5, 12.25], [100, -40]];
      const back = pts.map(([x, y]) => v.toWorld(...v.toScreen(x, y)));
      const centre = v.toScreen(3, -2);
      const up = v.toScreen(3, -1);  // one metre north is 50 px up the screen
      const before = v.toWorld(100, 60);
      v.zoomAt(2, 100, 60);
      const after = v.toWorld(100, 60);
      v.draw();
      const bar = v.scaleBarMetres;
      v.scale = 2000; v.draw();
      return { back, centre, up, before, after, scale: v.scale, bar, barZoomed: v.scaleBarMetres };
    }"""
    )
    for got, want in zip(r["back"], [[3, -2], [0, 0], [-7.5, 12.25], [100, -40]], strict=True):
        assert got == pytest.approx(want, abs=1e-9)
    assert r["centre"] == [w / 2, h / 2] and r["up"] == [w / 2, h / 2 - 50]
    assert r["after"] == pytest.approx(r["before"], abs=1e-9)  # the point under the cursor stays put
    assert r["bar"] == 1 and r["barZoomed"] == pytest.approx(0.05)  # 1/2/5 steps that fit 120 px


def test_pan_stops_follow_and_follow_recentres(page: Any) -> None:
    page.evaluate(VIEW_SETUP)
    page.evaluate("window.v.setPose({x_m: 5, y_m: 1, theta_rad: 0, stamp_ns: 1})")
    assert page.evaluate("[window.v.centre.x, window.v.centre.y]") == [5, 1]
    box = page.locator("canvas").bounding_box()
    page.mouse.move(box["x"] + 200, box["y"] + 150)
    page.mouse.down()
    page.mouse.move(box["x"] + 250, box["y"] + 150, steps=3)
    page.mouse.up()
    c = page.evaluate("[window.v.centre.x, window.v.follow]")
    assert c[0] < 5 and c[1] is False  # dragged east: the view looks further west
    page.evaluate("window.v.setPose({x_m: 6, y_m: 1, theta_rad: 0, stamp_ns: 2})")
    assert page.evaluate("window.v.centre.x") == c[0]  # not following
    page.evaluate("window.v.setFollow(true)")
    assert page.evaluate("[window.v.centre.x, window.v.centre.y]") == [6, 1]
    assert page.evaluate("window.v.trail.length") == 2


def test_joystick_drives_while_pressed_and_stops_on_release(page: Any) -> None:
    page.evaluate(TELEOP_SETUP)
    page.evaluate(
        """() => {
      const el = document.createElement('div');
      el.style.cssText = 'position: absolute; left: 0; top: 0; width: 100px; height: 100px';
      const knob = document.createElement('div');
      el.append(knob); document.body.append(el);
      window.tp.attachJoystick(el, knob);
    }"""
    )
    page.mouse.move(50, 50)
    page.mouse.down()
    page.mouse.move(50, 0, steps=3)  # full forward
    page.wait_for_function("window.sent.filter((m) => m.linear_mps > 0.19).length >= 2", timeout=WAIT_MS)
    d = drives(page)[-1]
    assert d["deadman"] and d["linear_mps"] == pytest.approx(0.2) and d["angular_radps"] == pytest.approx(0)
    page.mouse.move(100, 50, steps=3)  # full right: turn clockwise
    page.wait_for_function("window.sent.at(-1).angular_radps < -0.4", timeout=WAIT_MS)
    page.mouse.up()
    page.wait_for_function("!window.sent.at(-1).deadman", timeout=WAIT_MS)


# --- revision tools -----------------------------------------------------------------------

EDITOR_SETUP = """async (canEdit) => {
  document.body.innerHTML = `
    <select id="tool">
      <option>pan</option><option>brush</option><option>line</option><option>rect</option>
    </select>
    <select id="cell-value"><option>free</option><option>occupied</option><option>unknown</option></select>
    <input id="radius" type="range" min="0" max="1" step="0.05" value="0.15"><span id="radius-out"></span>
    <button id="undo">undo</button><button id="redo">redo</button>
    <p id="edit-status"></p><ol id="revisions"></ol>
    <canvas id="map" style="position: absolute; left: 0; top: 100px; width: 400px; height: 300px"></canvas>`;
  const { MapView } = await import('/js/mapview.js');
  const { RevisionEditor } = await import('/js/revisions.js');
  const v = new MapView(document.getElementById('map'));
  v.resize();
  v.follow = false; v.centre = { x: 0, y: 0 }; v.scale = 100;  // 1 px = 1 cm, world (0,0) at (200, 250)
  window.v = v;
  window.ed = new RevisionEditor(v, { toast: (t) => { window.toasted = t; }, canEdit: () => canEdit });
}"""


def _capture_posts(page: Any) -> list[dict[str, Any]]:
    posts: list[dict[str, Any]] = []

    def handle(route: Any) -> None:
        req = route.request
        if req.method == "POST":
            posts.append(req.post_data_json)
            body = {
                "version": len(posts),
                "can_undo": True,
                "can_redo": False,
                "revision": {"id": len(posts), "author": "t"},
            }
            route.fulfill(status=201, json=body)
        else:
            route.fulfill(
                status=200, json={"version": 0, "can_undo": False, "can_redo": False, "revisions": []}
            )

    page.route("**/api/revisions*", handle)
    return posts


def saved(page: Any, n: int) -> None:
    page.wait_for_function(
        f"document.getElementById('edit-status').textContent.startsWith('revision {n} saved')",
        timeout=WAIT_MS,
    )


def _drag(page: Any, points: list[tuple[float, float]]) -> None:
    page.mouse.move(*points[0])
    page.mouse.down()
    for p in points[1:]:
        page.mouse.move(*p, steps=4)
    page.mouse.up()


def test_brush_line_and_rect_strokes_become_world_space_revisions(page: Any) -> None:
    posts = _capture_posts(page)
    page.evaluate(EDITOR_SETUP, True)
    page.select_option("#cell-value", "occupied")
    page.select_option("#tool", "brush")
    _drag(page, [(200, 250), (250, 250), (250, 200)])  # world (0,0) -> (0.5,0) -> (0.5,0.5)
    saved(page, 1)
    brush = posts[-1]["shapes"][0]
    assert brush["kind"] == "brush" and brush["value"] == "occupied" and brush["radius_m"] == 0.15
    pts = brush["points_m"]
    assert pts[0] == pytest.approx([0.0, 0.0], abs=0.011) and pts[-1] == pytest.approx([0.5, 0.5], abs=0.011)
    assert len(pts) >= 4
    page.select_option("#tool", "line")
    page.fill("#radius", "0.25")
    page.dispatch_event("#radius", "input")
    _drag(page, [(100, 350), (300, 150)])
    page.wait_for_function(
        f"document.getElementById('edit-status').textContent.includes('revision {len(posts)}')"
    )
    page.wait_for_function("window.ed.busy !== undefined")
    line = posts[-1]["shapes"][0]
    assert line["kind"] == "line" and line["width_m"] == pytest.approx(0.5)
    assert line["p0_m"] == pytest.approx([-1.0, -1.0], abs=0.011) and line["p1_m"] == pytest.approx(
        [1.0, 1.0], abs=0.011
    )
    page.select_option("#tool", "rect")
    page.select_option("#cell-value", "unknown")
    _drag(page, [(300, 150), (200, 250)])
    page.wait_for_function(
        f"{len(posts)} === 3 || document.getElementById('edit-status').textContent.includes('3')"
    )
    rect = posts[-1]["shapes"][0]
    assert rect["kind"] == "rect" and rect["value"] == "unknown"
    assert [rect["x0_m"], rect["y0_m"], rect["x1_m"], rect["y1_m"]] == pytest.approx([1, 1, 0, 0], abs=0.011)
    assert len(posts) == 3


def test_pan_tool_and_viewers_never_post(page: Any) -> None:
    posts = _capture_posts(page)
    page.evaluate(EDITOR_SETUP, False)
    page.select_option("#tool", "brush")
    _drag(page, [(200, 250), (260, 250)])
    page.evaluate(EDITOR_SETUP, True)  # an operator, but with the pan tool
    _drag(page, [(200, 250), (260, 250)])
    assert page.evaluate("window.v.centre.x") < 0  # it panned instead
    page.wait_for_function("window.ed.listing !== null")
    assert posts == []


def test_drive_keys_work_with_a_select_focused_but_not_in_a_text_field(page: Any) -> None:
    page.evaluate(TELEOP_SETUP)
    page.evaluate(
        "document.body.innerHTML = '<select id=s><option>a</option><option>b</option></select><input id=t>'"
    )
    page.focus("#s")
    page.keyboard.down("Space")
    page.keyboard.down("ArrowUp")
    wait_sent(page, 3)
    assert drives(page)[-1]["deadman"] and drives(page)[-1]["linear_mps"] > 0
    assert page.evaluate("document.getElementById('s').selectedIndex") == 0
    page.keyboard.up("ArrowUp")
    page.keyboard.up("Space")
    page.wait_for_function("!window.sent.at(-1).deadman", timeout=WAIT_MS)
    page.focus("#t")
    page.evaluate("window.sent = []")
    page.keyboard.down("Space")
    page.keyboard.down("KeyW")
    wait_ticks(page, 4)
    assert not any(m["deadman"] for m in drives(page))  # only the tail of the earlier stop burst
    assert page.evaluate("document.getElementById('t').value") == " w"
    page.keyboard.up("KeyW")
    page.keyboard.up("Space")


# --- random and corrupted frames (hypothesis, one browser page for all examples) -----------

_cells = st.integers(1, 40).flatmap(
    lambda w: st.integers(1, 30).flatmap(
        lambda h: st.tuples(st.just(w), st.just(h), st.binary(min_size=w * h, max_size=w * h))
    )
)


@pytest.fixture(scope="module")
def shared_page(browser: Any, static_site: str) -> Iterator[Any]:
    ctx = browser.new_context()
    pg = ctx.new_page()
    pg.goto(f"{static_site}/__blank")
    try:
        yield pg
    finally:
        ctx.close()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    geo=_cells,
    version=st.integers(0, 2**53),
    origin=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4)),
    res=st.floats(0.001, 1.0),
)
def test_random_snapshots_decode_exactly(
    shared_page: Any, geo: tuple[int, int, bytes], version: int, origin: tuple[float, float], res: float
) -> None:
    w, h, cells = geo
    m = decode_in_browser(shared_page, encode(MapSnapshot(version, origin[0], origin[1], res, w, h, cells)))
    assert (m["map_version"], m["origin_x_m"], m["origin_y_m"], m["resolution_m"]) == (version, *origin, res)
    assert m["cells"] == np.frombuffer(cells, dtype=np.int8).tolist()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    tiles=st.lists(_cells, min_size=0, max_size=4),
    flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(1, 255)), min_size=1, max_size=4),
    cut=st.integers(0, 10_000),
)
def test_corrupted_frames_decode_or_fail_cleanly(
    shared_page: Any, tiles: list[tuple[int, int, bytes]], flips: list[tuple[int, int]], cut: int
) -> None:
    parts = tuple(Tile(i, 0, 64 * i, 0, w, h, c) for i, (w, h, c) in enumerate(tiles))
    msg = MapTiles(3, 0.0, 0.0, 0.05, 200, 200, parts)
    frame = bytearray(encode(msg))
    ok = decode_in_browser(shared_page, bytes(frame))
    want = [np.frombuffer(c, dtype=np.int8).tolist() for _, _, c in tiles]
    assert [t["cells"] for t in ok["tiles"]] == want
    for pos, x in flips:
        frame[pos % len(frame)] ^= x
    bad = bytes(frame[: max(4, len(frame) - cut % 8)])
    m = decode_in_browser(shared_page, bad)
    # Either a clean refusal, or a frame that is valid by its own header (a flipped cell byte).
    if "error" not in m:
        assert m["type"] in ("MapSnapshot", "MapTiles", "Scan")
    else:
        assert m["error"].split(":")[0] in ("FrameError", "TypeError", "RangeError")


# --- every command the console sends is one the server's parser accepts -------------------


def test_every_console_command_parses_on_the_server(browser: Any, static_site: str) -> None:
    """Drive the real index page (no robot behind it) and capture what it would send."""
    from server.stream.protocol import CLIENT_TYPES, parse_client

    ctx = browser.new_context(viewport={"width": 1400, "height": 900})
    page = ctx.new_page()
    try:
        page.goto(f"{static_site}/index.html")
        page.wait_for_function("window.amr !== undefined")
        # No robot here: stop the real socket's reconnect loop, then play the server's part.
        page.evaluate("window.amr.conn.stop()")
        page.wait_for_function("window.amr.conn.state === 'closed' && window.amr.conn.ws === null")
        page.evaluate(
            """() => {
          const a = window.amr;
          window.sent = [];
          a.conn.send = (m) => { window.sent.push(JSON.parse(JSON.stringify(m))); return true; };
          a.handle({ type: 'MapSnapshot', map_version: 5, origin_x_m: 0, origin_y_m: 0, resolution_m: 0.1,
                     width: 2, height: 2, cells: new Int8Array(4) });
          a.handle({ type: 'Hello', user: 'olga', role: 'operator', session_id: 's1', map_version: 5 });
          a.state.connected = true;
          a.handle({ type: 'LeaseState', holder_user: 'olga', holder_session: 's1' });
        }"""
        )
        page.wait_for_selector("#drive-panel", state="visible")
        page.click("#estop")
        # The server refuses the WebRTC offer: the video panel takes the JPEG lane.
        page.wait_for_function("window.sent.some((m) => m.type === 'VideoOffer')", timeout=WAIT_MS)
        page.evaluate("window.amr.handle({type: 'Error', reason: 'no WebRTC', msg_type: 'VideoOffer'})")
        # A JPEG-lane frame (undecodable here) is acknowledged all the same (flow control).
        page.evaluate(
            "window.amr.handle({type: 'VideoFrame', stamp_ns: 1, width: 2, height: 2, camera: 1, seq: 7,"
            " jpeg: new Uint8Array([1, 2, 3])})"
        )
        acked = "window.sent.some((m) => m.type === 'VideoAck' && m.seq === 7)"
        page.wait_for_function(acked, timeout=WAIT_MS)
        page.evaluate(
            "window.amr.handle({type: 'SafetyState', estop: true, reasons: ['e-stop'], stair_mode: false,"
            " max_linear_mps: 0.5, max_angular_radps: 1, watchdog_s: 0.3, ir_stop_distance_m: 0.3,"
            " pitch_limit_rad: 0.35, roll_limit_rad: 0.44})"
        )
        for sel in ("#estop-reset", "[data-preset='stairs_up']", "[data-camera='3']", "#record-toggle"):
            page.click(sel)
        page.fill("#front-target", "12")
        page.click("[data-target='front']")
        jog = page.locator("[data-arm='rear'][data-jog='-1']").bounding_box()
        page.mouse.move(jog["x"] + 5, jog["y"] + 5)
        page.mouse.down()
        page.mouse.up()
        page.click("#stair-mode")
        # Not localized, with a first guess: the holder sets the pose to it (SetPose).
        page.evaluate(
            "window.amr.handle({type: 'Localization', localized: false, source: null, searching: false,"
            " first_guess: {x_m: 1.5, y_m: 0.5, heading_rad: 0.25}, attempts: 0, last_score: null,"
            " last_uniqueness: null, message: 'continuing the saved map'})"
        )
        page.click("#use-guess")
        page.keyboard.down("Space")
        page.keyboard.down("KeyD")
        page.wait_for_function("window.sent.some((m) => m.type === 'Drive' && m.deadman)", timeout=WAIT_MS)
        page.keyboard.up("KeyD")
        page.keyboard.up("Space")
        page.evaluate(
            "Object.defineProperty(document, 'hidden', {value: true, configurable: true});"
            "document.dispatchEvent(new Event('visibilitychange'))"
        )
        # autonomy: a Ping is answered, goals by the form and by the map tool, the waypoint
        # list, Explore, and pause/resume/cancel once a mission is on
        page.evaluate("window.amr.handle({type: 'Ping', n: 7})")
        page.fill("#auto-x", "1.25")
        page.fill("#auto-y", "-0.5")
        page.click("#auto-form-go")
        page.fill("#auto-h", "90")
        page.click("#auto-form-add")
        page.click("#auto-goal")
        box = page.locator("#map").bounding_box()
        page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.click("#auto-run")
        page.click("#auto-explore")
        mission = (
            "window.amr.handle({type: 'AutonomyState', state: '%s', mode: 'goal', goal: null, waypoints: [],"
            " waypoint_index: 0, path: [[0, 0], [1, 1]], remaining_m: 1, progress: 0.5, reason: null,"
            " owner: 'olga', goals_reached: 0, link_behaviour: 'stop', ready: true})"
        )
        page.evaluate(mission % "active")
        page.click("#auto-pause")
        page.evaluate(mission % "paused")
        page.click("#auto-resume")
        page.click("#auto-cancel")
        page.click("#release-lease")
        page.evaluate("window.amr.handle({ type: 'LeaseState', holder_user: null, holder_session: null })")
        page.click("#take-lease")
        sent = page.evaluate("window.sent")
    finally:
        ctx.close()
    for m in sent:
        parse_client(json.dumps(m))  # raises ProtocolError on anything the server would refuse
    kinds = {m["type"] for m in sent}
    # SaveMap goes over HTTP (POST /api/map/save) so the console can show where it went.
    assert kinds == set(CLIENT_TYPES) - {"SaveMap"}, set(CLIENT_TYPES) - kinds
    assert {"type": "Pong", "n": 7} in sent
    assert {"type": "Goal", "x_m": 1.25, "y_m": -0.5, "theta_rad": None} in sent
    runs = [m for m in sent if m["type"] == "Waypoints" and m["run"]]
    assert runs and runs[0]["waypoints"][0]["theta_rad"] == pytest.approx(math.pi / 2)
    assert [m["action"] for m in sent if m["type"] == "AutonomyControl"] == ["pause", "resume", "cancel"]
    assert {"front_target_rad": pytest.approx(12 * 3.14159265 / 180)}.items() <= next(
        m for m in sent if "front_target_rad" in m
    ).items()
