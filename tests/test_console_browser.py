"""The console in a real browser (headless Chromium) against the whole authenticated stack.

The page shows the robot and a track; `use lstm` swaps the policy; the e-stop
button zeroes the base within 0.5 s as an independent subscriber sees it; the
feedback button gives a press and a release; an arrow key turns the robot; a
visitor sees the scene and the button only, and a request forged over its own
WebSocket is refused by the server; a visitor's open page goes to the login page
when the user is removed, and the log out button ends the session. Screenshots
go to the test's folder.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.console_browser import Stack, chromium_path, log_in
from tests.helpers import LOADED, wait_for

pytestmark = pytest.mark.timeout(300)
ROBOT = "consoletest"


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    path = chromium_path()
    if path is None:
        pytest.skip(
            "no Chromium: `bash scripts/setup.sh` installs Debian's (apt-get install chromium)"
        )
    playwright_api = pytest.importorskip("playwright.sync_api", reason="pip install -e '.[dev]'")
    with playwright_api.sync_playwright() as p:
        try:
            # --no-sandbox: CI runs as root, where Chromium's sandbox will not start.
            browser = p.chromium.launch(executable_path=path, headless=True, args=["--no-sandbox"])
        except Exception as exc:
            pytest.skip(f"Chromium at {path} does not launch: {exc}")
        try:
            yield browser
        finally:
            browser.close()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    stack = Stack(tmp_path_factory.mktemp("console"), ROBOT)
    try:
        stack.start()
        yield stack
    finally:
        stack.stop()


@pytest.fixture
def operator(browser: Any, stack: Stack) -> Iterator[Any]:
    context = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = context.new_page()
    log_in(page, stack.url, "operator", stack.password("operator"))
    try:
        yield page
    finally:
        context.close()


def test_the_scene_shows_the_robot_and_a_track_within_5_s(
    operator: Any, stack: Stack, tmp_path: Path
) -> None:
    start = time.monotonic()
    operator.wait_for_function(
        "(() => { const s = document.getElementById('scene').dataset;"
        " return s.robot === '1' && Number(s.tracks) >= 1; })()",
        timeout=5000,
    )
    print(f"\nrobot and tracks drawn {time.monotonic() - start:.2f} s after login")
    operator.check("#show-laser")
    operator.check("#show-rgbd")
    operator.check("#show-truth")
    assert wait_for(lambda: operator.is_visible("#input"), timeout=5)
    time.sleep(2.0)  # a trail, an input image and the health table
    assert stack.watch is not None and stack.watch.policy is not None
    assert stack.watch.policy.active == "dbsoc"  # the screenshot: DBSoC driving, group task
    operator.screenshot(path=str(tmp_path / "console.png"), full_page=True)


def test_use_lstm_swaps_the_policy(operator: Any, stack: Stack, tmp_path: Path) -> None:
    watch = stack.watch
    assert watch is not None
    button = operator.get_by_role("button", name="use lstm", exact=True)
    button.wait_for(timeout=10000)
    button.click()
    swapped = wait_for(lambda: watch.policy is not None and watch.policy.active == "lstm", 20)
    assert swapped, watch.policy
    operator.wait_for_function(
        "document.getElementById('panel-policy').dataset.active === 'lstm'", timeout=5000
    )
    operator.wait_for_selector("#timeline li.swap", timeout=5000)  # the swap's trial/event
    operator.screenshot(path=str(tmp_path / "swapped.png"), full_page=True)
    operator.get_by_role("button", name="use dbsoc", exact=True).click()  # as it was
    assert wait_for(lambda: watch.policy is not None and watch.policy.active == "dbsoc", 20)


def _heading(stack: Stack, since: float) -> list[float]:
    assert stack.watch is not None
    return [o.theta for o in stack.watch.odom_since(since)]


def test_holding_an_arrow_key_turns_the_robot(operator: Any, stack: Stack) -> None:
    time.sleep(0.5)
    operator.locator("#scene").click()  # focus on the page, not in a field
    since = time.monotonic()
    operator.keyboard.down("ArrowLeft")
    time.sleep(2.0)
    operator.keyboard.up("ArrowLeft")
    headings = _heading(stack, since)
    turned = sum(abs(math.remainder(b - a, math.tau)) for a, b in itertools.pairwise(headings))
    print(f"\nturned {turned:.2f} rad in 2 s of a held arrow key (0.8 rad/s asked)")
    assert turned > 0.4, turned


def test_the_estop_button_zeroes_the_base_within_half_a_second(operator: Any, stack: Stack) -> None:
    watch = stack.watch
    assert watch is not None
    operator.locator("#scene").click()
    operator.keyboard.down("ArrowLeft")  # the base turning, so a zero is news
    try:
        assert wait_for(
            lambda: any(abs(m.omega) > 0.2 for _, m in watch.base_since(time.monotonic() - 0.2)),
            timeout=5,
        )
        clicked = time.monotonic()
        operator.click("#estop")
        assert wait_for(lambda: watch.safety is not None and watch.safety.estop_latched, 3)
        time.sleep(0.6)
    finally:
        operator.keyboard.up("ArrowLeft")
    after = watch.base_since(clicked)
    zero = next(at for at, m in after if m.v == 0 and m.omega == 0)
    assert all(m.v == 0 and m.omega == 0 for at, m in after if at >= zero)
    print(f"\ne-stop click -> base/cmd_vel zero: {(zero - clicked) * 1000:.0f} ms")
    assert zero - clicked < 0.5
    # Reset stands behind a confirmation: the first click alone changes nothing.
    operator.click("#reset")
    time.sleep(0.5)
    assert watch.safety is not None and watch.safety.estop_latched
    operator.click("#reset-confirm")
    assert wait_for(lambda: watch.safety is not None and not watch.safety.estop_latched, 3)


def test_a_visitor_presses_the_button_and_cannot_swap_the_policy(
    browser: Any, stack: Stack, tmp_path: Path
) -> None:
    watch = stack.watch
    assert watch is not None
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    page = context.new_page()
    try:
        log_in(page, stack.url, "ana", stack.password("ana"))
        page.wait_for_function("Number(document.getElementById('scene').dataset.tracks) >= 1")
        assert page.is_visible("#panel-scene") and page.is_visible("#feedback")
        for hidden in ("#panel-policy", "#panel-safety", "#panel-teleop", "#panel-health"):
            assert not page.is_visible(hidden), hidden
        # Hold the button half a second.
        before = len(watch.feedback)
        page.hover("#feedback")
        page.mouse.down()
        time.sleep(0.5)
        page.mouse.up()
        assert wait_for(lambda: len(watch.feedback) >= before + 2, timeout=3)
        press, release = watch.feedback[before : before + 2]
        assert (press.pressed, release.pressed) == (True, False)
        assert press.visitor == release.visitor == "ana"
        page.screenshot(path=str(tmp_path / "visitor.png"), full_page=True)
        # The page has no policy button; a request forged over its own socket is refused.
        page.evaluate(
            "window.consoleSend(JSON.stringify({id: 999, do: 'policy',"
            " request: {op: 'use', policy: 'hardcoded'}}))"
        )
        page.wait_for_function("document.getElementById('toast').textContent.includes('may not')")
        assert "role visitor" in page.inner_text("#toast")
        time.sleep(1.0)
        assert watch.policy is not None and watch.policy.active == "dbsoc"
        # And the server never sent it what its panels do not show.
        topics = page.evaluate("Object.keys(window.consoleState.topics)")
        assert "policy/status" not in topics and "safety/status" not in topics, topics
    finally:
        context.close()


def _visitor_page(browser: Any, stack: Stack, name: str) -> tuple[Any, Any]:
    """A new visitor `name`, logged in on a page of its own, its socket connected."""
    stack.secrets.add(name, "visitor")
    context = browser.new_context(viewport={"width": 1200, "height": 800})
    page = context.new_page()
    log_in(page, stack.url, name, stack.password(name))
    page.wait_for_function("document.getElementById('conn').textContent === 'connected'")
    return context, page


def test_a_removed_visitor_s_open_page_goes_to_the_login_page(browser: Any, stack: Stack) -> None:
    context, page = _visitor_page(browser, stack, "vic")
    try:
        removed = time.monotonic()
        stack.secrets.remove("vic")  # `telesocial users remove vic`, the console left running
        page.wait_for_url(f"{stack.url}/login?ended=*", timeout=int(2000 * LOADED))
        took = time.monotonic() - removed
        print(f"\nuser removed -> the page at the login page in {took * 1000:.0f} ms")
        assert took < 2.0 * LOADED
        assert page.inner_text("#login-error") == "logged out: user removed"
        page.goto(f"{stack.url}/")  # the page's cookie is refused from now on
        assert page.url == f"{stack.url}/login"
    finally:
        context.close()


def test_the_log_out_button_ends_the_session(browser: Any, stack: Stack) -> None:
    context, page = _visitor_page(browser, stack, "lee")
    try:
        page.click("#logout")
        page.wait_for_url(f"{stack.url}/login?ended=*", timeout=5000)
        assert page.inner_text("#login-error") == "logged out"
        page.goto(f"{stack.url}/")
        assert page.url == f"{stack.url}/login"
    finally:
        context.close()
