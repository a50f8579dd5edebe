"""`TrainConfig`'s late-learning options: their defaults, their validation, their flags."""

from __future__ import annotations

import pytest

from mjx_toolgym.config import TrainConfig, make_train_config
from mjx_toolgym.train_args import _field_docs, build_parser


def test_the_late_learning_options_default_to_off():
    config = make_train_config()
    assert (config.eval_actor_tau, config.lr_schedule, config.lr_final_fraction) == (
        0.0,
        "constant",
        0.1,
    )
    on = make_train_config(eval_actor_tau=1, lr_schedule="cosine", lr_final_fraction=0)
    assert (on.eval_actor_tau, on.lr_final_fraction) == (1.0, 0.0)  # whole numbers as floats


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (dict(eval_actor_tau=-0.1), r"eval_actor_tau=-0\.1: must be 0 .* or in \(0, 1\]"),
        (dict(eval_actor_tau=1.5), r"eval_actor_tau=1\.5: must be 0"),
        (dict(eval_actor_tau="0.1"), r"eval_actor_tau='0\.1': must be a number"),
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
        ["--eval-actor-tau", "0.005", "--lr-schedule", "linear", "--lr-final-fraction", "0.2"]
    )
    assert (args.eval_actor_tau, args.lr_schedule, args.lr_final_fraction) == (
        0.005,
        "linear",
        0.2,
    )
    for name in ("eval_actor_tau", "lr_schedule", "lr_final_fraction"):
        assert len(docs[name]) > 40, name
