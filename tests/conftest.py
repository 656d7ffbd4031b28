import dataclasses

import pytest

import ilc
import numpy_reference as ref


@pytest.fixture
def link():
    return ilc.SingleLink()


@pytest.fixture
def link_params(link):
    return dataclasses.asdict(link)


@pytest.fixture
def link_fns(link_params):
    return (lambda k, x, u: ref.single_link_step(link_params, x, u)), (lambda k, x: ref.single_link_output(link_params, x))
