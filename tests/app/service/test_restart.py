"""A service killed mid-session: after a restart on the same data dir the session is interrupted,
and its trajectory up to the kill is served."""

from __future__ import annotations

from service_server import Server, wait_state


def test_a_session_running_at_a_sigkill_comes_back_interrupted_with_its_trajectory(tmp_path):
    server = Server(tmp_path / "data").start()
    try:
        with server.client() as c:
            sid = c.post("/api/v1/sessions", json={"source": "sim://lab?seed=1&scale=0.25"}).json()["id"]
            s = wait_state(c, sid, ("running",), frames=10)
        server.kill()
        server.start()
        with server.client() as c:
            listed = {x["id"]: x for x in c.get("/api/v1/sessions").json()}
            assert listed[sid]["state"] == "interrupted"
            assert "stopped while this session ran" in listed[sid]["error"]
            text = c.get(f"/api/v1/sessions/{sid}/trajectory", params={"format": "tum"}).text
            kept = [x for x in text.splitlines() if not x.startswith("#")]
            assert len(kept) >= s["frames"] >= 10
            assert listed[sid]["frames"] == len(kept)
            assert c.get(f"/api/v1/sessions/{sid}/pose").status_code == 200
            assert c.post(f"/api/v1/sessions/{sid}/stop").json()["state"] == "interrupted"
            assert c.get(f"/api/v1/sessions/{sid}/mesh").status_code == 404
    finally:
        server.stop()
