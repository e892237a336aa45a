"""The AIRL recipe's BackgroundFit: the planner's copy changes only when a fit is joined."""

import threading

import pytest
import torch

from recipes.airl.builders import BackgroundFit


def test_the_copy_follows_the_live_module_only_at_join():
    live, planned = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    release = threading.Event()

    def fit(data):
        with torch.no_grad():
            live.weight.fill_(data)
        release.wait(10)
        return {"fitted": data}

    background = BackgroundFit(fit, [(live, planned)])
    background.copy_weights()
    before = planned.weight.clone()
    background.start(3.0)
    with pytest.raises(RuntimeError, match="already running"):
        background.start(4.0)
    torch.testing.assert_close(planned.weight, before)  # acting on the previous fit
    release.set()
    assert background.wait() == {"fitted": 3.0}
    torch.testing.assert_close(planned.weight, torch.full((1, 2), 3.0))
    assert background.wait() is None  # nothing pending


def test_a_failed_fit_is_raised_in_the_main_thread():
    def fit(data):
        raise ValueError("WorldModelLoss: reward contains NaN")

    background = BackgroundFit(fit, [])
    background.start(None)
    with pytest.raises(RuntimeError, match="background world-model fit failed") as info:
        background.join()
    assert "NaN" in str(info.value.__cause__)
