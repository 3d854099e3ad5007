"""twin.validation.config_from_overrides: NAME=VALUE strings -> a frozen config, every bad item a named error."""

from dataclasses import dataclass

import pytest

from twin.validation import config_from_overrides, require_positive


@dataclass(frozen=True, kw_only=True)
class Demo:
    rate: float = 1.0
    count: int = 2
    on: bool = False
    name: str = "x"

    def __post_init__(self):
        require_positive(self, "rate")


def test_values_parse_by_field_type_and_the_rest_stay_default():
    cfg, given = config_from_overrides(Demo, ["rate = 2.5", "count=3", "on=yes"])
    assert cfg == Demo(rate=2.5, count=3, on=True) and given == {"rate": 2.5, "count": 3, "on": True}
    assert config_from_overrides(Demo, []) == (Demo(), {})


@pytest.mark.parametrize("items, message", [
    (["rate"], "takes NAME=VALUE"),
    (["=1"], "takes NAME=VALUE"),
    (["speed=1"], "unknown Demo setting 'speed'; valid: rate, count, on, name"),
    (["rate=1", "rate=2"], "rate is given twice"),
    (["rate=nan"], "rate takes a finite number"),
    (["count=2.5"], "count takes an integer"),
    (["on=maybe"], "on takes true or false"),
    (["name=y"], "cannot be set as NAME=VALUE"),
    (["rate=-1"], "Demo.rate must be positive"),
])
def test_bad_items_are_value_errors_that_name_the_culprit(items, message):
    with pytest.raises(ValueError, match=message):
        config_from_overrides(Demo, items)
