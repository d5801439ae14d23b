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
