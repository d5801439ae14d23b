"""app/warmup.py: the start-up warm-up reaches every compiled kernel of the sparse selected
inversion (so the first sparse network does not pay for numba), and can be turned off."""

from __future__ import annotations

import pytest

from app import warmup
from engine.sparse import takahashi


def test_warm_up_compiles_every_kernel_of_the_selected_inversion():
    seconds = warmup.warm_up()
    assert seconds > 0
    kernels = (takahashi.takahashi_csc, takahashi.lookup_pairs, takahashi.group_grams)
    assert all(k.signatures for k in kernels), [k.__name__ for k in kernels
                                                if not k.signatures]


@pytest.mark.parametrize("value, on", [("0", False), ("false", False), ("no", False),
                                       ("1", True), ("", True)])
def test_warm_up_at_start_can_be_turned_off(monkeypatch, value, on):
    monkeypatch.setenv("BAARDA_WARM_UP", value)
    assert warmup.enabled() is on
    if not on:
        assert warmup.start_in_background() is None


def test_the_start_up_examples_reach_every_fast_path_and_answer_200():
    """At start the serving process serves a 404 (every route's state built) and one stored
    example per fast-path endpoint; each must be a real computation, not an error."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings
    from app.workers import FAST_PATHS

    app = create_app(Settings(workers=0))
    requests = warmup.example_requests(app)
    assert requests[0] == (warmup.NOT_FOUND_PATH, "GET", b"")
    assert {path.decode() for path, _, _ in requests[1:]} == FAST_PATHS
    client = TestClient(app)
    assert client.get(warmup.NOT_FOUND_PATH.decode()).status_code == 404
    for path, _method, body in requests[1:]:
        r = client.post(path.decode(), content=body, headers={"content-type": "application/json"})
        assert r.status_code == 200, (path, r.text[:300])


def test_the_lifespan_serves_the_examples_before_the_first_request_and_freezes_the_heap(
        monkeypatch):
    import gc

    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    served: list[bytes] = []
    original = warmup.example_requests

    def spy(app):
        requests = original(app)
        served.extend(path for path, _, _ in requests)
        return requests

    monkeypatch.setenv("BAARDA_WARM_UP", "1")
    monkeypatch.setattr(warmup, "example_requests", spy)
    monkeypatch.setattr(warmup, "start_in_background", lambda: None)  # not the sparse solver
    gc.unfreeze()
    try:
        with TestClient(create_app(Settings(workers=0))) as client:
            assert len(served) > 1 and served == [p for p, _, _ in original(client.app)]
            assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()
