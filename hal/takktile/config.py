"""Config of the TakkTile reader (:class:`hal.takktile.array.TakkTileArray`) and the parsing of its bus string."""

from __future__ import annotations

from dataclasses import dataclass, field

from hal.config import check_int, check_positive, check_range
from hal.errors import ConfigError
from hal.takktile.processing import ProcessingConfig

CAN_INTERFACES_WITHOUT_BITRATE = ("virtual", "socketcan")  # bitrate is set by `ip link` (socketcan) or meaningless


@dataclass(frozen=True, kw_only=True)
class BusSpec:
    """A parsed bus string: ``kind`` "i2c" (``i2c_bus`` number) or "can" (python-can ``interface`` and ``channel``)."""

    kind: str
    i2c_bus: int = -1
    interface: str = ""
    channel: str = ""

    def __str__(self) -> str:
        return f"i2c:{self.i2c_bus}" if self.kind == "i2c" else f"can:{self.interface}:{self.channel}"


def parse_bus(bus: str, *, field_name: str = "bus") -> BusSpec:
    """``"i2c:1"`` -> /dev/i2c-1; ``"can:INTERFACE:CHANNEL"`` -> python-can (slcan, socketcan, virtual, pcan, kvaser, ...).

    The channel is everything after the second colon, so ``can:slcan:/dev/ttyACM0@115200`` keeps python-can's ``@baud``.
    """
    kind, _, rest = str(bus).partition(":")
    if kind == "i2c":
        if not rest.isdigit():
            raise ConfigError(field_name, f"I2C bus must be 'i2c:N' (N = /dev/i2c-N), got {bus!r}")
        return BusSpec(kind="i2c", i2c_bus=int(rest))
    if kind == "can":
        interface, _, channel = rest.partition(":")
        if not interface or not channel:
            raise ConfigError(
                field_name, f"CAN bus must be 'can:INTERFACE:CHANNEL', got {bus!r}",
                hint="e.g. can:slcan:/dev/ttyACM0, can:socketcan:can0, can:virtual:takktile, can:pcan:PCAN_USBBUS1",
            )
        return BusSpec(kind="can", interface=interface, channel=channel)
    raise ConfigError(field_name, f"bus must start with 'i2c:' or 'can:', got {bus!r}")


@dataclass(frozen=True, kw_only=True)
class TakkTileConfig:
    """Where the TakkTile cells are, how fast to read them, and how to process them."""

    # which link: "i2c:1" | "can:slcan:PORT" | "can:socketcan:can0" | "can:virtual:CHANNEL" | any "can:IFACE:CHANNEL"
    bus: str = "i2c:1"
    # taxel layout JSON (None: the shipped default, hal.layout.DEFAULT_LAYOUT: 60 taxels); frames are in its order
    layout: str | None = None
    # per-taxel offset/gain/temperature-coefficient JSON (None: identity), see hal.takktile.calibration
    calibration: str | None = None
    # sampling rate: I2C cycles per second, or the rate the CAN bridge is asked to stream at
    rate_hz: float = 100.0
    # opening the link and hearing from every strip (I2C discovery, or the bridge's first status) must finish within this
    connect_timeout_s: float = 2.0
    # after the bridge answered, wait at most this long for the coefficients of all its cells (CAN)
    coefficient_timeout_s: float = 1.0
    # connect fails (DeviceInitError) when fewer cells than this answer: a reader with no cells is a wiring fault
    min_alive_cells: int = 1
    # after this many failed cycles in a row the reader reports the link as failed in read() (it keeps retrying)
    max_consecutive_errors: int = 20
    # I2C: wait between starting all conversions and reading (datasheet: 1 to 1.6 ms typical, 3 ms maximum in one source)
    i2c_conversion_wait_s: float = 0.0016
    # I2C: use I2C_SLAVE_FORCE (needed only when a kernel driver has claimed 0x60)
    i2c_force: bool = False
    # I2C: how often cells absent at connect are probed again (their coefficients are read when they appear); 0 = never
    i2c_reprobe_interval_s: float = 2.0
    # CAN: nominal bitrate given to python-can where the interface takes one (slcan, pcan, kvaser; not socketcan/virtual)
    can_bitrate: int = 1_000_000
    # CAN: first id of the bridge's 16-id block (see docs/takktile-can.md); a multiple of 16
    can_base_id: int = 0x540
    # CAN over slcan: wait after opening the serial port (Arduino-style adapters reset on open and need about 2 s)
    slcan_settle_s: float = 0.1
    processing: ProcessingConfig = field(default_factory=ProcessingConfig)

    def __post_init__(self) -> None:
        parse_bus(self.bus)
        check_range("rate_hz", self.rate_hz, 0.1, 2000.0)
        check_positive("connect_timeout_s", self.connect_timeout_s)
        check_positive("coefficient_timeout_s", self.coefficient_timeout_s)
        check_range("i2c_conversion_wait_s", self.i2c_conversion_wait_s, 0.0, 0.1)
        check_positive("i2c_reprobe_interval_s", self.i2c_reprobe_interval_s, allow_zero=True)
        check_positive("slcan_settle_s", self.slcan_settle_s, allow_zero=True)
        for name in ("min_alive_cells", "max_consecutive_errors", "can_bitrate", "can_base_id"):
            v = getattr(self, name)
            check_int(name, v, low=0)
        if self.can_base_id % 16 or self.can_base_id > 0x7F0:
            raise ConfigError("can_base_id", f"must be a multiple of 16 in 0..0x7F0, got {self.can_base_id:#x}")
        if self.max_consecutive_errors < 1:
            raise ConfigError("max_consecutive_errors", "must be >= 1")

    @property
    def bus_spec(self) -> BusSpec:
        return parse_bus(self.bus)
