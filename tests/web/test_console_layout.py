"""The console's layout, touch, keyboard and contrast in headless Chromium against ``serve --sim``
at phone (390x844, 360x740), tablet (820x1180, 2 device px per CSS px) and desktop (1440x900).

Bounding boxes say that nothing spills past the viewport's width and that the E-STOP (and,
while driving on a phone, the joystick) stays in the viewport; contrast ratios are computed
from computed styles (WCAG 2.x relative luminance)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.web.test_console_e2e import OPERATOR, WAIT_MS, Console, shot, take_lease, wait_online
from tests.web.test_console_e2e import console as console  # the module's own server (fixture)

pytestmark = pytest.mark.browser

SIZES = {
    "phone": {
        "viewport": {"width": 390, "height": 844},
        "device_scale_factor": 3,
        "is_mobile": True,
        "has_touch": True,
    },
    "small-phone": {
        "viewport": {"width": 360, "height": 740},
        "device_scale_factor": 2,
        "is_mobile": True,
        "has_touch": True,
    },
    "tablet": {
        "viewport": {"width": 820, "height": 1180},
        "device_scale_factor": 2,
        "is_mobile": True,
        "has_touch": True,
    },
    "desktop": {"viewport": {"width": 1440, "height": 900}, "device_scale_factor": 1},
}


def login(browser: Any, console: Console, size: str) -> Any:
    ctx = browser.new_context(**SIZES[size])
    page = ctx.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{console.base}/")
    page.fill("#username", OPERATOR[0])
    page.fill("#password", OPERATOR[1])
    page.click("#login-button")
    page.wait_for_url(f"{console.base}/", timeout=WAIT_MS)
    wait_online(page)
    page.errors = errors
    return page


@pytest.fixture
def pages() -> Iterator[list[Any]]:
    opened: list[Any] = []
    yield opened
    for p in opened:
        p.context.close()


FRAMES = """(n) => new Promise((resolve) => {
  const step = () => (--n <= 0 ? resolve() : requestAnimationFrame(step));
  requestAnimationFrame(step);
})"""

SPILLS = """() => {
  const W = document.documentElement.clientWidth;
  const out = [];
  for (const el of document.querySelectorAll('body *')) {
    const r = el.getBoundingClientRect();
    if (r.width === 0 || r.height === 0) continue;
    // inside a scroll box the box clips it; only what reaches the page counts
    let clipped = false;
    for (let p = el.parentElement; p && p !== document.body; p = p.parentElement) {
      const o = getComputedStyle(p).overflowX;
      if (o === 'auto' || o === 'hidden' || o === 'scroll') { clipped = true; break; }
    }
    if (!clipped && (r.right > W + 0.5 || r.left < -0.5)) {
      out.push(`${el.tagName}#${el.id}.${el.className} ${r.left}..${r.right}`);
    }
  }
  return { scrollWidth: document.documentElement.scrollWidth, W, out };
}"""

IN_VIEW = """(sel) => {
  const r = document.querySelector(sel).getBoundingClientRect();
  return r.width > 0 && r.top >= 0 && r.left >= 0 && r.bottom <= innerHeight && r.right <= innerWidth;
}"""


RECTS = """() => Object.fromEntries(['header', '.toolbar', '#map', '#estop', '#drive-panel'].map((s) => {
  const r = document.querySelector(s).getBoundingClientRect();
  return [s, [r.top, r.bottom, r.left, r.right]];
}))"""


@pytest.mark.parametrize("size", ["phone", "small-phone", "tablet", "desktop"])
def test_nothing_spills_and_the_estop_stays_in_view(
    browser: Any, console: Console, size: str, pages: list[Any]
) -> None:
    page = login(browser, console, size)
    pages.append(page)
    take_lease(page)
    page.evaluate(FRAMES, 10)
    spill = page.evaluate(SPILLS)
    assert spill["scrollWidth"] <= spill["W"], spill
    assert spill["out"] == [], spill["out"]
    shot(page, f"layout-{size}")
    assert page.evaluate(IN_VIEW, "#estop")
    assert page.evaluate(IN_VIEW, "#map"), page.evaluate(RECTS)  # the robot's map is on screen at the top
    if size in ("phone", "small-phone"):
        # driving: the joystick and the E-STOP float over the page, wherever it is scrolled
        assert page.evaluate(IN_VIEW, "#joystick")
        shot(page, f"layout-{size}-driving")
        page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
        page.evaluate(FRAMES, 3)
        assert page.evaluate(IN_VIEW, "#joystick") and page.evaluate(IN_VIEW, "#estop")
        # they do not cover each other
        est = page.locator("#estop").bounding_box()
        joy = page.locator("#joystick").bounding_box()
        assert est is not None and joy is not None
        assert joy["x"] + joy["width"] <= est["x"] or joy["y"] + joy["height"] <= est["y"]
        page.evaluate("window.scrollTo(0, 0)")
    shot(page, f"layout-{size}")
    page.click("#release-lease")
    assert page.errors == []


@pytest.mark.parametrize("size", ["phone", "tablet"])
def test_primary_controls_are_at_least_44_px(
    browser: Any, console: Console, size: str, pages: list[Any]
) -> None:
    page = login(browser, console, size)
    pages.append(page)
    take_lease(page)
    small = page.evaluate(
        """() => {
      // a checkbox's target is its label (44 px high), checked as such
      const sel = '.bar button, .toolbar button, .toolbar select, .toolbar input:not([type=checkbox]),'
        + ' #drive-panel button, #arms-panel button, #arms-panel input:not([type=checkbox]),'
        + ' .toolbar label, .presets label';
      const out = [];
      for (const el of document.querySelectorAll(sel)) {
        const r = el.getBoundingClientRect();
        if (r.width === 0) continue;  // hidden
        const what = `${el.tagName}#${el.id} ${el.textContent.trim().slice(0, 20)}`;
        if (r.width < 44 || r.height < 44) out.push(`${what} ${r.width}x${r.height}`);
      }
      return out;
    }"""
    )
    assert small == []
    page.click("#release-lease")


def test_tablet_map_is_sized_once_per_layout_change_and_not_blank(
    browser: Any, console: Console, pages: list[Any]
) -> None:
    page = login(browser, console, "tablet")
    pages.append(page)
    page.evaluate(FRAMES, 30)
    first = page.evaluate("window.amr.view.resizes")
    page.evaluate(FRAMES, 60)
    got = page.evaluate(
        """() => {
      const v = window.amr.view, box = v.canvas.parentElement;
      const px = v.ctx.getImageData(0, 0, v.canvas.width, v.canvas.height).data;
      let light = 0;  // free cells are drawn white (254)
      for (let i = 0; i < px.length; i += 4) if (px[i] === 254) light++;
      return { resizes: v.resizes, w: v.canvas.width, h: v.canvas.height,
               want: [Math.round(box.clientWidth * devicePixelRatio),
                      Math.round(box.clientHeight * devicePixelRatio)],
               light };
    }"""
    )
    assert first <= 2 and got["resizes"] == first, got  # settled: no loop
    assert [got["w"], got["h"]] == got["want"]
    assert got["light"] > 100  # the map is drawn, not blank
    # one layout change (rotate to landscape) -> exactly one more resize
    page.set_viewport_size({"width": 1180, "height": 820})
    page.wait_for_function(f"window.amr.view.resizes > {first}", timeout=WAIT_MS)
    page.evaluate(FRAMES, 30)
    assert page.evaluate("window.amr.view.resizes") == first + 1


def test_zoom_is_in_metres_and_pinch_zooms(browser: Any, console: Console, pages: list[Any]) -> None:
    phone = login(browser, console, "phone")  # 3 device px per CSS px
    pages.append(phone)
    flat = login(browser, console, "desktop")
    pages.append(flat)
    flat.set_viewport_size({"width": 390, "height": 844})
    flat.wait_for_function(
        "Math.abs(document.getElementById('map').getBoundingClientRect().width"
        f" - {phone.evaluate('document.getElementById(`map`).getBoundingClientRect().width')}) < 1",
        timeout=WAIT_MS,
    )
    # and its canvas has taken the new size (the ResizeObserver ran)
    flat.wait_for_function(
        "(() => { const v = window.amr.view, box = v.canvas.parentElement;"
        " return v.canvas.width === Math.round(box.clientWidth * devicePixelRatio); })()",
        timeout=WAIT_MS,
    )
    a, b = phone.evaluate("window.amr.view.viewWidthM()"), flat.evaluate("window.amr.view.viewWidthM()")
    assert a == pytest.approx(b, rel=0.02)  # the same metres across, whatever the pixel density
    assert phone.text_content("#zoom-level").startswith("view ")
    # pinch: two real touch points moving apart, through the DevTools input domain
    box = phone.locator("#map").bounding_box()
    assert box is not None
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    cdp = phone.context.new_cdp_session(phone)
    before = phone.evaluate("window.amr.view.cssPxPerM")

    def touch(kind: str, d: float) -> None:
        points = (
            [] if kind == "touchEnd" else [{"x": cx - d, "y": cy, "id": 1}, {"x": cx + d, "y": cy, "id": 2}]
        )
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": points})

    touch("touchStart", 20)
    for d in range(25, 85, 5):
        touch("touchMove", d)
    touch("touchEnd", 0)
    after = phone.evaluate("window.amr.view.cssPxPerM")
    assert after == pytest.approx(before * 80 / 20, rel=0.1)


KEY_REACH = """() => {
  const seen = new Set(window.__focused);
  const want = [...document.querySelectorAll('button, select, input, a[href], canvas[tabindex], summary')]
    .filter((el) => el.getBoundingClientRect().width > 0 && !el.disabled && el.tabIndex >= 0);
  return want.filter((el) => !seen.has(el))
    .map((el) => `${el.tagName}#${el.id} ${el.textContent.trim().slice(0, 16)}`);
}"""


def test_every_control_is_reachable_and_arm_jog_works_from_the_keyboard(
    browser: Any, console: Console, pages: list[Any]
) -> None:
    page = login(browser, console, "desktop")
    pages.append(page)
    take_lease(page)
    page.evaluate(
        "window.__focused = []; document.addEventListener('focusin', (e) => window.__focused.push(e.target))"
    )
    for _ in range(120):
        page.keyboard.press("Tab")
    assert page.evaluate(KEY_REACH) == []
    # jog the front arm with Enter held on its "up" button; letting go stops it
    front0 = page.evaluate("window.amr.state.telemetry.front_arm_rad")
    page.focus("[data-arm='front'][data-jog='1']")
    page.keyboard.down("Enter")
    page.wait_for_function(f"window.amr.state.telemetry.front_arm_rad > {front0} + 0.05", timeout=WAIT_MS)
    page.keyboard.up("Enter")
    page.wait_for_function(
        "(() => { const t = window.amr.state.telemetry; const a = t.front_arm_rad;"
        " return new Promise((r) => setTimeout("
        "() => r(Math.abs(window.amr.state.telemetry.front_arm_rad - a) < 1e-3), 400)); })()",
        timeout=WAIT_MS,
    )
    # a preset from the keyboard, and the active one shown
    page.focus("[data-preset='stairs_up']")
    page.keyboard.press("Enter")
    assert page.text_content("#preset-state") == "preset: stairs up"
    assert page.get_attribute("[data-preset='stairs_up']", "aria-pressed") == "true"
    assert page.get_attribute("[data-preset='flat']", "aria-pressed") == "false"
    page.focus("[data-preset='flat']")
    page.keyboard.press("Enter")
    page.click("#release-lease")
    assert page.errors == []


CONTRAST = """() => {
  const lum = (c) => {
    const [r, g, b] = c.map((v) => {
      v /= 255;
      return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4;
    });
    return 0.2126 * r + 0.7152 * g + 0.0722 * b;
  };
  const rgba = (s) => {
    const m = s.match(/[\\d.]+/g).map(Number);
    return [m[0], m[1], m[2], m.length > 3 ? m[3] : 1];
  };
  const bgOf = (el) => {
    for (let e = el; e; e = e.parentElement) {
      const c = rgba(getComputedStyle(e).backgroundColor);
      if (c[3] > 0.5) return c;
    }
    return rgba(getComputedStyle(document.body).backgroundColor);
  };
  const out = [];
  let checked = 0;
  for (const el of document.querySelectorAll('body *')) {
    const direct = [...el.childNodes].some((n) => n.nodeType === 3 && n.textContent.trim());
    if (!direct || el.getBoundingClientRect().width === 0 || el.closest('[hidden]') || el.disabled) continue;
    if (el.closest('.uplot')) continue;  // chart legend colours are the series colours
    const cs = getComputedStyle(el);
    const fg = rgba(cs.color), bg = bgOf(el);
    const l1 = lum(fg), l2 = lum(bg);
    const ratio = (Math.max(l1, l2) + 0.05) / (Math.min(l1, l2) + 0.05);
    const px = parseFloat(cs.fontSize), bold = Number(cs.fontWeight) >= 700;
    const large = px >= 24 || (bold && px >= 18.66);
    checked++;
    const what = `${el.tagName}#${el.id}.${el.className} "${el.textContent.trim().slice(0, 20)}"`;
    if (ratio < (large ? 3 : 4.5)) out.push(`${what} ${ratio.toFixed(2)}`);
  }
  return { out, checked };
}"""


def test_text_and_active_states_meet_wcag_aa_contrast(
    browser: Any, console: Console, pages: list[Any]
) -> None:
    page = login(browser, console, "desktop")
    pages.append(page)
    take_lease(page)
    page.click("[data-camera='2']")  # an active button
    page.wait_for_selector("[data-camera='2'].active", timeout=WAIT_MS)
    assert page.text_content("#conn") == "online"
    got = page.evaluate(CONTRAST)
    assert got["checked"] > 40 and got["out"] == [], got["out"]
    page.click("[data-camera='1']")
    page.click("#release-lease")
