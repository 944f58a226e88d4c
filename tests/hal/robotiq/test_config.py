"""RobotiqConfig validation and construction through the backend registry."""

from __future__ import annotations

import pytest

from hal.config import config_from_dict
from hal.errors import ConfigError
from hal.registry import BACKENDS, resolve
from hal.robotiq.config import RobotiqConfig
from hal.types import GripperMode


def test_defaults_are_the_manuals() -> None:
    c = RobotiqConfig(port="/dev/ttyUSB0")
    assert (c.model, c.slave_id, c.baudrate) == ("3f", 9, 115200)
    assert c.poll_hz == 0 and c.transaction_limit_s == pytest.approx((c.retries + 1) * c.timeout_s)


@pytest.mark.parametrize("field, value", [
    ("port", ""), ("model", "3F"), ("slave_id", 0), ("slave_id", 248), ("baudrate", 0), ("timeout_s", 0.0),
    ("retries", -1), ("retries", True), ("poll_hz", -1.0), ("position_max", 256), ("speed_min", -1),
    ("receive_mode", "busy"), ("status_read", "coils"), ("wait_poll_s", 0.0),
])
def test_invalid_fields_are_named(field: str, value: object) -> None:
    kwargs = {"port": "/dev/ttyUSB0", field: value}
    with pytest.raises(ConfigError) as info:
        RobotiqConfig(**kwargs)  # type: ignore[arg-type]
    assert info.value.field == field


def test_cross_field_rules() -> None:
    with pytest.raises(ConfigError, match="position_min"):
        RobotiqConfig(port="p", position_min=200, position_max=100)
    with pytest.raises(ConfigError, match="FC04"):
        RobotiqConfig(port="p", status_read="input")
    assert RobotiqConfig(port="p", model="2f", status_read="input").status_read == "input"
    with pytest.raises(ConfigError, match="basic"):
        RobotiqConfig(port="p", model="2f", activation_mode=GripperMode.PINCH)


def test_keyword_only_and_frozen() -> None:
    with pytest.raises(TypeError):
        RobotiqConfig("/dev/ttyUSB0")  # type: ignore[misc]
    c = RobotiqConfig(port="p")
    with pytest.raises(AttributeError):
        c.port = "q"  # type: ignore[misc]


def test_from_dict_and_registry() -> None:
    cls = resolve("gripper", "robotiq")
    assert BACKENDS["gripper"]["robotiq"] == "hal.robotiq.driver:RobotiqGripper"
    assert cls.config_class is RobotiqConfig
    cfg = config_from_dict(RobotiqConfig, {"port": "/dev/ttyUSB1", "model": "2f", "timeout_s": 1, "activation_mode": "basic"},
                           path="gripper")
    assert cfg.timeout_s == 1.0 and cfg.model == "2f" and cfg.activation_mode == GripperMode.BASIC
    with pytest.raises(ConfigError) as info:
        config_from_dict(RobotiqConfig, {"port": "/dev/ttyUSB1", "timeout": 1}, path="gripper")
    assert info.value.field == "gripper.timeout" and "timeout_s" in str(info.value)
