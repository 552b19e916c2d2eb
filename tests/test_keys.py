"""The shared unknown-key check behind every config reader."""

import pytest

from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError


def test_known_keys_pass():
    check_known_keys({"lr": 1, "gamma": 2}, ["lr", "gamma", "lam"], "cfg")


def test_near_miss_gets_a_suggestion_and_the_valid_list():
    with pytest.raises(ConfigError) as info:
        check_known_keys({"learning_rat": 1}, ["learning_rate", "gamma"], "run.toml [ppo]")
    message = str(info.value)
    assert message.startswith("run.toml [ppo]: unknown key 'learning_rat'")
    assert "did you mean 'learning_rate'?" in message
    assert message.endswith("valid keys: gamma, learning_rate")


def test_far_miss_gets_no_suggestion_and_all_unknown_are_named():
    with pytest.raises(ConfigError) as info:
        check_known_keys(["zzz", "gama"], ["gamma"], "cfg", what="policy key")
    message = str(info.value)
    assert "unknown policy keys 'gama' (did you mean 'gamma'?), 'zzz';" in message
    assert "'zzz' (did" not in message
