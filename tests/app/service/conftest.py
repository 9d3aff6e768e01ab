"""Fixtures: a real ``fusemap serve`` on loopback shared by a test module."""

import pytest

from service_server import Server


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("serve") / "data").start()
    yield s
    s.stop()


@pytest.fixture
def api(server):
    with server.client() as c:
        yield c
