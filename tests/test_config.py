"""`TrainConfig`'s learning-rate schedule options: their defaults, their validation, their
flags."""

from __future__ import annotations

import pytest

from mjx_toolgym.config import TrainConfig, make_train_config
from mjx_toolgym.train import _field_docs, build_parser


def test_the_late_learning_options_default_to_off():
    config = make_train_config()
    assert (config.lr_schedule, config.lr_final_fraction) == ("constant", 0.1)
    on = make_train_config(lr_schedule="cosine", lr_final_fraction=0)
    assert on.lr_final_fraction == 0.0  # whole numbers as floats


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (dict(lr_schedule="step"), r"lr_schedule='step': choose one of constant, linear, cosine"),
        (dict(lr_final_fraction=-0.5), r"lr_final_fraction=-0\.5: must be in \[0, 1\]"),
        (dict(lr_final_fraction=2.0), r"lr_final_fraction=2\.0: must be in \[0, 1\]"),
        (dict(lr_final_fraction=float("nan")), r"lr_final_fraction=nan: must be a finite"),
    ],
)
def test_bad_values_are_refused_naming_the_field_the_value_and_the_fix(overrides, message):
    with pytest.raises(ValueError, match=message):
        make_train_config(**overrides)


def test_each_option_is_a_documented_flag():
    docs = _field_docs()
    args = build_parser(TrainConfig()).parse_args(
        ["--lr-schedule", "linear", "--lr-final-fraction", "0.2"]
    )
    assert (args.lr_schedule, args.lr_final_fraction) == ("linear", 0.2)
    for name in ("lr_schedule", "lr_final_fraction"):
        assert len(docs[name]) > 40, name
