import dataclasses
import sys

import pytest

import ilc
import numpy_reference as ref


@pytest.fixture(autouse=True)
def _no_figure_left_open():
    """Every test starts without open matplotlib figures, whatever ran before it on its
    worker (python-control's plot draws into the current figure): the figures a test made
    are closed after it."""
    yield
    if "matplotlib.pyplot" in sys.modules:
        sys.modules["matplotlib.pyplot"].close("all")


@pytest.fixture
def link():
    return ilc.SingleLink()


@pytest.fixture
def link_params(link):
    return dataclasses.asdict(link)


@pytest.fixture
def link_fns(link_params):
    return (lambda k, x, u: ref.single_link_step(link_params, x, u)), (lambda k, x: ref.single_link_output(link_params, x))
