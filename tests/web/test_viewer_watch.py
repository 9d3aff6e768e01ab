"""Map updates flow to the live view only while a browser watches it, as the service wires it
(``ServiceState.build``): a real session's engine process, the view's process and Debian's headless
chromium. Unwatched, the engine extracts no map at all (the view's map stays empty while frames
arrive); a browser that connects gets the whole map; the session's end sends the final map."""

from __future__ import annotations

import time

import pytest

from browser_kit import CHROMIUM, FLAGS, chromium, free_port, wait_for

pytestmark = pytest.mark.skipif(
    not CHROMIUM.is_file(),
    reason=f"no chromium at {CHROMIUM}: `apt-get install -y chromium` (or set FUSEMAP_CHROMIUM) for the browser tests",
)


@pytest.fixture(scope="module")
def browser():
    yield from chromium(FLAGS)


def test_the_map_reaches_the_view_only_while_a_browser_watches_and_at_the_end(browser, tmp_path):
    from app.service.state import ServiceConfig, ServiceState

    state = ServiceState.build(ServiceConfig(data_dir=tmp_path, token="watch-token-0123456789", viewer_port=free_port()))
    try:
        viewer = state.viewer
        assert viewer.wait_ready(60) and viewer.watchers == 0 and state.manager.map_watched is False
        s = state.manager.create("sim://lab?seed=1&scale=0.25")
        sid = s.info.id
        wait_for(lambda: s.snapshot().frames >= 15, 240, "the session did not map 15 frames")
        unwatched = viewer.describe(30)[sid]
        # no map work for nobody: not one map update reached the view while frames did
        assert unwatched["frames"] > 0 and unwatched["map_updates"] == 0 and unwatched["map_points"] == 0, unwatched

        page = browser.new_page(viewport={"width": 800, "height": 600})
        try:
            page.goto(viewer.url)
            wait_for(lambda: viewer.watchers == 1, 60, "the view never counted the browser", page=page)
            assert state.manager.map_watched is True
            watched = wait_for(lambda: (d := viewer.describe(30)[sid])["map_points"] > 0 and d, 60,
                               "the whole map did not reach the view once a browser watched", page=page)
            assert watched["map_chunks"] > 0
        finally:
            page.close()
        wait_for(lambda: viewer.watchers == 0, 30, "the view still counts a closed browser")
        assert state.manager.map_watched is False
        time.sleep(3)  # an update the engine made before it heard lands meanwhile; then none come
        before_end = viewer.describe(30)[sid]
        time.sleep(2.5)
        assert viewer.describe(30)[sid]["map_updates"] == before_end["map_updates"], "map updates went on unwatched"

        state.manager.stop(sid)
        assert s.finished.wait(60), "the session did not stop"
        end = time.monotonic() + 30
        final = viewer.describe(30)[sid]
        while final["running"] and time.monotonic() < end:
            final = viewer.describe(30)[sid]
        assert not final["running"] and final["map_updates"] == before_end["map_updates"] + 1, (final, before_end)  # the final map
        assert final["map_points"] >= 0.9 * watched["map_points"], (final, watched)
        assert final["frames"] >= watched["frames"]
    finally:
        state.close()
