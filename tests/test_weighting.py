import numpy as np
import pytest

from asqrl.errors import AsqError
from asqrl.weighting import Rationality


def test_the_papers_rule():
    r = Rationality(high=5.0, low=0.5)
    under = np.array([False, True, False])
    assert r.initial(under).tolist() == [5.0, 0.5, 5.0]
    assert r.targeted(under).tolist() == [0.5, 5.0, 0.5]
    assert r.uniform(3).tolist() == [5.0, 5.0, 5.0]


@pytest.mark.parametrize("high,low", [(0.0, 0.0), (1.0, -1.0), (np.inf, 0.0)])
def test_invalid_levels(high, low):
    with pytest.raises(AsqError):
        Rationality(high, low)
