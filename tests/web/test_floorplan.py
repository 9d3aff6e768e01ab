"""The page's 2D floor plan in a browser without WebGL (Debian's chromium, headless, 3D APIs off),
against a real ``fusemap serve``: during a live simulated lab session the grid grows and the robot's
marker moves; a click on the plan sends a localization hint."""

from __future__ import annotations

import pytest

from browser_kit import NO_WEBGL, chromium, wait_for
from test_page import TOKEN, service, shot, sign_in, start, stop_via_api  # noqa: F401


@pytest.fixture(scope="module")
def browser():
    yield from chromium(NO_WEBGL)


@pytest.fixture
def page(browser, service):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
    ctx.route(f"{service['base']}/viewer/**", lambda route: route.abort())
    pg = ctx.new_page()
    pg.set_default_timeout(120_000)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    yield pg
    ctx.close()
    assert not errors, f"the page raised: {errors}"


def _plan(page) -> tuple[int, str]:
    c = page.get_by_test_id("floorplan")
    return int(c.get_attribute("data-cells") or 0), c.get_attribute("data-robot") or ""


def test_floor_plan_grows_and_follows_the_robot_without_webgl(page, service):
    sign_in(page, service)
    assert page.evaluate("() => document.createElement('canvas').getContext('webgl') === null")
    sid = start(page, "sim://lab?seed=1&scale=0.25")
    try:
        first = wait_for(lambda: (p := _plan(page))[0] > 0 and p[1] and p, 240, "the floor plan never showed a grid and a robot", page=page)
        grown = wait_for(lambda: (p := _plan(page))[0] > first[0] and p, 240, "the floor plan's grid did not grow", page=page)
        moved = wait_for(lambda: (p := _plan(page))[1] != first[1] and p, 240, "the robot's marker did not move", page=page)
        assert grown[0] > first[0] and moved[1] != first[1]
        shot(page, "floorplan")
        # a click on the plan: a hint with a large covariance reaches the session
        box = page.get_by_test_id("floorplan").bounding_box()
        with page.expect_response(lambda r: r.url.endswith(f"/sessions/{sid}/poses") and r.request.method == "POST") as resp:
            page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        assert resp.value.status == 202, resp.value.text()
        body = resp.value.request.post_data_json
        assert body["covariance"][0][0] >= 0.25 and len(body["T"]) == 4
        # the page says so on a line the grid's refresh leaves alone
        hint = page.get_by_test_id("floorplan-hint")
        wait_for(lambda: "Hint sent" in hint.inner_text(), 30, "the page never said the hint was sent", page=page)
        assert page.get_by_test_id("floorplan").get_attribute("data-hint")
    finally:
        stop_via_api(service, sid)
