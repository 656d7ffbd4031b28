"""Configuration: TOML loading, defaults, and that every default is documented."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

import ilc

ROOT = Path(__file__).resolve().parents[1]


def test_defaults_are_the_paper_experiment():
    cfg = ilc.ExperimentConfig()
    assert cfg.plant == ilc.SingleLink()
    np.testing.assert_array_equal(cfg.law.learning_gain, [[2.0, 2.0]])
    assert cfg.reference.horizon == 60 and cfg.reference.final_angle_deg == 90.0
    assert cfg.run.trials == 50
    run = cfg.learning_run()
    np.testing.assert_array_equal(run.u0, np.zeros((1, 60)))  # u_0 = 0


def test_config_from_toml_file_and_dict_agree():
    cfg = ilc.load_config(ROOT / "examples" / "single_link.toml")
    assert cfg.plant == ilc.SingleLink()
    a = cfg.learning_run().run()
    b = ilc.paper_experiment().learning_run().run()
    np.testing.assert_array_equal(a.max_abs_error, b.max_abs_error)


def test_frozen():
    cfg = ilc.ExperimentConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.run = ilc.RunConfig(trials=3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ilc.SingleLink().n = 3.0


def test_unknown_keys_are_refused():
    with pytest.raises(ilc.ConfigError, match="trails"):
        ilc.config_from_dict({"run": {"trails": 3}})


def _documented_defaults(text):
    """`key = value` pairs of the tables in docs/configuration.md."""
    return dict(re.findall(r"^\| `(\w+)` \| `([^`]*)` \|", text, flags=re.M))


@pytest.mark.parametrize(
    "cls",
    [ilc.SingleLink, ilc.TwoLinkArm, ilc.ReferenceConfig, ilc.RunConfig, ilc.Disturbance, ilc.TheoryConfig],
)
def test_every_default_is_documented(cls):
    text = (ROOT / "docs" / "configuration.md").read_text()
    section = text.split(f"<!-- {cls.__name__} -->")[1].split("<!--")[0]
    documented = _documented_defaults(section)
    if cls is ilc.Disturbance:
        defaults = ilc.config.DEFAULT_DISTURBANCE
    else:
        defaults = cls()
    for f in dataclasses.fields(cls):
        assert f.name in documented, f"{cls.__name__}.{f.name} is not in docs/configuration.md"
        value = getattr(defaults, f.name)
        shown = documented[f.name]
        if value is None:
            assert shown == "none", (f.name, shown)
        elif isinstance(value, bool):
            assert shown == str(value).lower()
        else:
            assert float(shown) == pytest.approx(float(value), rel=1e-12), (f.name, shown, value)


def test_configuration_objects_pickle(link):
    import pickle

    y_d, x0 = link.reference()
    run = ilc.LearningRun(link, ilc.LearningLaw([[2.0, 2.0]]), y_d, x0, trials=5,
                          disturbance=ilc.Disturbance(b_w=1e-3, seed=4))
    again = pickle.loads(pickle.dumps(run))
    np.testing.assert_array_equal(again.run().y, run.run().y)
    assert pickle.loads(pickle.dumps(ilc.ExperimentConfig())).plant == ilc.SingleLink()
    for obj in (ilc.TwoLinkArm(), ilc.LinearTimeVarying(np.eye(2), np.ones((2, 1)), np.ones((1, 2)))):
        assert pickle.loads(pickle.dumps(obj)).dims == obj.dims


@pytest.mark.parametrize("cls", list(ilc.law.LAWS.values()), ids=lambda c: c.__name__)
def test_every_law_key_is_documented(cls):
    text = (ROOT / "docs" / "configuration.md").read_text()
    section = text.split(f"<!-- {cls.__name__} -->")[1].split("<!--")[0].split("\n\n")[0]
    rows = dict(re.findall(r"^\| `(\w+)` \| ([^|]*) \|", section, flags=re.M))
    for f in dataclasses.fields(cls):
        assert f.name in rows, f"{cls.__name__}.{f.name} is not in docs/configuration.md"
        shown = rows[f.name].strip()
        if f.default is dataclasses.MISSING:
            assert shown == "required", (f.name, shown)
        elif f.default is None:
            assert shown == "`none`", (f.name, shown)
        elif isinstance(f.default, bool):
            assert shown == f"`{str(f.default).lower()}`", (f.name, shown)
        elif isinstance(f.default, str):
            assert shown == f'`"{f.default}"`', (f.name, shown)
        else:
            assert float(shown.strip("`")) == pytest.approx(float(f.default)), (f.name, shown)
    assert f'type = "{cls.kind}"' in text
