"""CAN layer (festgp.can) on python-can's in-process ``virtual`` interface, one channel per test."""

from __future__ import annotations

import logging
import math
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from festgp.can import (
    COMMAND_MESSAGE,
    FEEDBACK_MESSAGE,
    STATUS_MESSAGE,
    CanConfig,
    CanFrameError,
    CarCommand,
    ChecksumError,
    CommandSender,
    ControllerStatus,
    CounterMonitor,
    CounterStatus,
    DriveCommand,
    FaultCode,
    FeedbackFrame,
    FeedbackReader,
    Mode,
    NonFiniteValueError,
    RackMap,
    crc8_sae_j1850,
    decode,
    encode_command,
    encode_feedback,
    encode_status,
    frame_checksum,
    load_dbc,
)
from festgp.can.codec import resolution

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rack_map(car):
    return RackMap.from_car(car)


@pytest.fixture
def channel():
    return f"festgp-test-{uuid.uuid4().hex[:10]}"


@pytest.fixture
def rx(channel):
    """The car's side of the virtual bus."""
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def drain(bus) -> list:
    frames = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        frames.append(decode(msg))
    return frames


def make_sender(channel, rack_map, **kw):
    cfg = CanConfig(interface="virtual", channel=channel, **kw)
    return CommandSender(cfg, rack_map=rack_map)


# --- DBC ------------------------------------------------------------------------------------


def test_dbc_loads_and_covers_the_car(car):
    db = load_dbc()
    assert load_dbc() is db  # cached
    ids = {m.name: m.frame_id for m in db.messages}
    assert ids == {COMMAND_MESSAGE: 0x100, STATUS_MESSAGE: 0x101, FEEDBACK_MESSAGE: 0x200}
    for m in db.messages:
        assert not m.is_extended_frame and m.length == 8
        assert m.get_signal_by_name("AliveCounter").length == 4
        assert m.get_signal_by_name("Checksum").start == 56
    cmd = db.get_message_by_name(COMMAND_MESSAGE)
    fb = db.get_message_by_name(FEEDBACK_MESSAGE)
    rack_mm = car.ackermann.max_rack_m * 1e3
    for sig in (cmd.get_signal_by_name("RackPosCmd"), fb.get_signal_by_name("RackPos")):
        assert sig.minimum <= -rack_mm and sig.maximum >= rack_mm
    acc = cmd.get_signal_by_name("TargetAccel")
    assert acc.minimum <= -15.0 and acc.maximum >= 15.0
    speed = cmd.get_signal_by_name("TargetSpeed")
    assert speed.minimum == 0.0 and speed.maximum >= 40.0 > car.params.limits.top_speed_mps
    rate = cmd.get_signal_by_name("SteerRateCmd")
    assert rate.maximum >= car.params.limits.max_steer_rate_radps
    wheel = fb.get_signal_by_name("WheelSpeedFL")
    assert wheel.maximum * car.params.chassis.wheel_radius_m >= 40.0
    # The raw bit widths actually reach the declared ranges (no silent overflow).
    for m in db.messages:
        for s in m.signals:
            raw_max = 2 ** (s.length - s.is_signed) - 1
            assert s.maximum <= raw_max * s.scale + s.offset + 1e-9, s.name
    assert dict(cmd.get_signal_by_name("Mode").choices) == {m.value: m.name for m in Mode}
    status_codes = dict(
        db.get_message_by_name(STATUS_MESSAGE).get_signal_by_name("FaultCode").choices
    )
    assert status_codes == {c.value: c.name for c in FaultCode}


def test_crc8_check_value_and_id_in_checksum():
    assert crc8_sae_j1850(b"123456789") == 0x4B
    payload = bytes(range(7))
    assert frame_checksum(0x100, payload) != frame_checksum(0x101, payload)
    assert frame_checksum(0x100, payload) == crc8_sae_j1850(b"\x00\x01" + payload)


# --- codec ----------------------------------------------------------------------------------


def test_command_round_trip_within_resolution():
    rng = np.random.default_rng(0)
    res = resolution(COMMAND_MESSAGE)
    for i in range(200):
        cmd = CarCommand(
            accel_mps2=float(rng.uniform(-20, 20)),
            speed_mps=float(rng.uniform(0, 40)),
            rack_m=float(rng.uniform(-0.04, 0.04)),
            steer_rate_radps=float(rng.uniform(-2, 2)),
            mode=Mode(i % 3),
        )
        enc = encode_command(cmd, counter=i)
        assert enc.clipped == ()
        dec = decode(enc.message)
        assert dec.name == COMMAND_MESSAGE and dec.counter == i % 16
        out = dec.value
        assert out.mode == cmd.mode
        assert abs(out.accel_mps2 - cmd.accel_mps2) <= res["TargetAccel"] / 2 + 1e-12
        assert abs(out.speed_mps - cmd.speed_mps) <= res["TargetSpeed"] / 2 + 1e-12
        assert abs(out.rack_m - cmd.rack_m) <= res["RackPosCmd"] / 2 + 1e-12
        assert abs(out.steer_rate_radps - cmd.steer_rate_radps) <= res["SteerRateCmd"] / 2 + 1e-12


def test_status_and_feedback_round_trip():
    st = decode(
        encode_status(
            ControllerStatus(0.01234, 7, FaultCode.STALE_STATE, Mode.SAFE_STOP), 5
        ).message
    )
    assert st.value.fault is FaultCode.STALE_STATE and st.value.mode is Mode.SAFE_STOP
    assert st.value.fallback_count == 7 and abs(st.value.solve_time_s - 0.01234) <= 5e-6
    fb = decode(encode_feedback(FeedbackFrame(-0.0213, (10.0, 20.1, 30.3, 199.9)), 9).message)
    assert fb.counter == 9 and abs(fb.value.rack_m + 0.0213) <= 1e-5
    assert np.allclose(fb.value.wheel_speed_radps, (10.0, 20.1, 30.3, 199.9), atol=0.1 + 1e-9)


def test_encode_clips_to_dbc_range_and_rejects_nonfinite():
    enc = encode_command(CarCommand(-99.0, -3.0, 0.5, 9.0), counter=0)
    assert set(enc.clipped) == {"TargetAccel", "TargetSpeed", "RackPosCmd", "SteerRateCmd"}
    out = decode(enc.message).value
    assert (out.accel_mps2, out.speed_mps, out.rack_m, out.steer_rate_radps) == pytest.approx(
        (-20.0, 0.0, 0.04, 2.0)
    )
    big = encode_status(ControllerStatus(10.0, 10**6), 0)
    assert set(big.clipped) == {"SolveTime", "FallbackCount"}
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(NonFiniteValueError):
            encode_command(CarCommand(bad, 1.0, 0.0, 0.0), counter=0)
    with pytest.raises(ValueError):
        encode_command(CarCommand(0.0, 1.0, 0.0, 0.0, mode=5), counter=0)


def test_corrupted_frames_are_rejected():
    msg = encode_command(CarCommand(3.0, 12.0, 0.01, 0.3), counter=4).message
    assert decode(msg).value.speed_mps == pytest.approx(12.0)
    for byte in range(8):
        for bit in range(8):
            data = bytearray(msg.data)
            data[byte] ^= 1 << bit
            bad = can.Message(arbitration_id=0x100, data=data, is_extended_id=False)
            with pytest.raises(ChecksumError):
                decode(bad)
    # A valid payload under another ID fails the checksum (the ID is part of the CRC).
    with pytest.raises(ChecksumError):
        decode(can.Message(arbitration_id=0x101, data=msg.data, is_extended_id=False))
    with pytest.raises(CanFrameError, match="unknown frame ID"):
        decode(can.Message(arbitration_id=0x123, data=msg.data, is_extended_id=False))
    with pytest.raises(CanFrameError, match="bytes"):
        decode(can.Message(arbitration_id=0x100, data=msg.data[:7], is_extended_id=False))
    # Raw value outside the DBC range with a correct checksum: acceleration raw 2047 = 20.47.
    data = bytearray(msg.data)
    data[0], data[1] = 0xFF, (data[1] & 0xF0) | 0x07
    data[7] = frame_checksum(0x100, data[:7])
    with pytest.raises(CanFrameError, match="TargetAccel"):
        decode(can.Message(arbitration_id=0x100, data=data, is_extended_id=False))


def test_counter_monitor_detects_repeats_and_skips():
    mon = CounterMonitor()
    seq = [14, 15, 0, 0, 3, 4]
    got = [mon.update(c) for c in seq]
    assert got == [
        (CounterStatus.FIRST, 0),
        (CounterStatus.OK, 0),
        (CounterStatus.OK, 0),
        (CounterStatus.REPEATED, 0),
        (CounterStatus.SKIPPED, 2),
        (CounterStatus.OK, 0),
    ]


# --- sender ---------------------------------------------------------------------------------


def test_sender_frames_decode_to_the_command(channel, rx, rack_map, car):
    sender = make_sender(channel, rack_map, send_rate_hz=1000.0)
    try:
        steers = np.linspace(-0.6, 0.6, 13)  # beyond full lock at both ends
        for i, steer in enumerate(steers):
            t = 0.01 * i
            sender.mark_state(t)
            assert sender.send(DriveCommand(1.5, 8.0, float(steer), -0.25), t)
        frames = drain(rx)
        assert len(frames) == len(steers)
        assert [f.counter for f in frames] == [i % 16 for i in range(len(steers))]
        table = car.ackermann
        for f, steer in zip(frames, steers, strict=True):
            assert f.value.mode is Mode.DRIVE
            assert f.value.accel_mps2 == pytest.approx(1.5)
            assert f.value.steer_rate_radps == pytest.approx(-0.25)
            expect = np.clip(rack_map.rack_m(float(steer)), -table.max_rack_m, table.max_rack_m)
            assert abs(f.value.rack_m - expect) <= 0.5e-5 + 1e-12
        # The inverse map agrees with the forward table: rack -> angle gives the angle back.
        ch = car.params.chassis
        for steer in (-0.3, -0.05, 0.0, 0.12, 0.4):
            back = float(
                table.bicycle_angle(rack_map.rack_m(steer), ch.track_width_m, ch.wheelbase_m)
            )
            assert back == pytest.approx(steer, abs=1e-6)
        assert sender.stats["commands_sent"] == len(steers) and sender.stats["clipped"] == 0
    finally:
        sender.close()


def test_nonfinite_command_gives_safe_stop_never_nan(channel, rx, rack_map):
    sender = make_sender(channel, rack_map, send_rate_hz=1000.0, safe_stop_decel_mps2=6.0)
    try:
        sender.mark_state(0.0)
        assert sender.send(DriveCommand(1.0, 10.0, 0.2, 0.1), 0.0)
        held = drain(rx)[0].value.rack_m
        rng = np.random.default_rng(1)
        t, bad = 0.0, 0
        for _ in range(60):
            t += 0.01
            vals = rng.uniform(-5, 5, 4)
            if rng.random() < 0.5:
                vals[rng.integers(4)] = rng.choice([math.nan, math.inf, -math.inf])
                bad += 1
            sender.mark_state(t)
            sender.send(DriveCommand(*map(float, vals)), t)
        sender.mark_state(t + 0.1)
        sender.send(DriveCommand(1.0, 10.0, 0.2, 0.1), t + 0.1)
        sender.send(DriveCommand(1.0, 10.0, 0.2, 0.1), math.nan)  # a non-finite clock
        bad += 1
        assert sender.last_sent.mode is Mode.SAFE_STOP
        frames = drain(rx)
        assert sender.stats["nonfinite"] == bad
        assert len(frames) >= 30  # every frame decoded: checksum and DBC range hold
        for f in frames:
            v = f.value
            assert all(
                map(math.isfinite, (v.accel_mps2, v.speed_mps, v.rack_m, v.steer_rate_radps))
            )
            if v.mode is Mode.SAFE_STOP:
                assert v.steer_rate_radps == 0.0 and v.speed_mps == 0.0
                assert v.accel_mps2 == pytest.approx(-6.0)
        stops = [f.value for f in frames if f.value.mode is Mode.SAFE_STOP]
        assert stops and sender.stats["safe_stop_frames"] == len(stops)
        # A NaN right after the first good command holds that command's rack position.
        sender2 = make_sender(channel + "b", rack_map)
        sender2.mark_state(0.0)
        sender2.send(DriveCommand(1.0, 10.0, 0.2, 0.1), 0.0)
        sender2.send(DriveCommand(1.0, math.nan, 0.2, 0.1), 0.001)
        assert sender2.last_sent.mode is Mode.SAFE_STOP
        assert sender2.last_sent.rack_m == pytest.approx(held, abs=0.5e-5)
        assert sender2.fault_code is FaultCode.NON_FINITE
        sender2.close()
    finally:
        sender.close()


def test_rate_limit_holds_and_merges(channel, rx, rack_map):
    sender = make_sender(channel, rack_map, send_rate_hz=50.0, watchdog_s=1.0)
    try:
        sent_at = []
        for k in range(500):  # 1 kHz for 0.5 s
            t = k * 1e-3
            sender.mark_state(t)
            if sender.send(DriveCommand(0.0, 0.01 * k, 0.0, 0.0), t):
                sent_at.append(t)
        frames = drain(rx)
        assert len(frames) == len(sent_at) == 25
        assert np.min(np.diff(sent_at)) >= 0.02 - 1e-9
        assert sender.stats["rate_limited"] == 475
        assert sender.stats["merged"] == 475 - 1  # all held but the newest were superseded
        # The newest held command goes out at the next free slot, from tick().
        assert not sender.tick(0.4995)
        assert sender.tick(0.5)
        last = drain(rx)
        assert len(last) == 1 and last[0].value.speed_mps == pytest.approx(4.99)
        assert not sender.tick(0.6)  # nothing held: no repeat of a driving command
        assert drain(rx) == []
    finally:
        sender.close()


def test_watchdog_fires_and_recovers(channel, rx, rack_map):
    sender = make_sender(channel, rack_map, watchdog_s=0.1, safe_stop_period_s=0.05)
    try:
        assert sender.in_safe_stop and sender.fault_code is FaultCode.NOT_STARTED
        for k in range(10):  # 20 Hz up to t = 0.45
            t = 0.05 * k
            sender.mark_state(t)
            assert sender.send(DriveCommand(2.0, 10.0, 0.05, 0.0), t)
        assert not sender.in_safe_stop
        assert not sender.tick(0.5) and not sender.tick(0.54)  # age < watchdog_s: fresh
        assert sender.tick(0.551)
        (stop,) = drain(rx)[-1:]
        assert stop.value.mode is Mode.SAFE_STOP and stop.value.steer_rate_radps == 0.0
        assert stop.value.accel_mps2 < 0.0
        assert sender.stats["watchdog_trips"] == 1
        assert sender.fault_code is FaultCode.STALE_STATE
        assert not sender.tick(0.58)  # repeats every safe_stop_period_s
        assert sender.tick(0.61)
        assert [f.value.mode for f in drain(rx)] == [Mode.SAFE_STOP]
        # Fresh state and command: driving again.
        sender.mark_state(0.7)
        assert sender.send(DriveCommand(2.0, 10.0, 0.05, 0.0), 0.7)
        assert drain(rx)[-1].value.mode is Mode.DRIVE and not sender.in_safe_stop
        # Commands keep coming, but the state stops: safe stop from send() itself.
        for k in range(1, 5):
            sender.send(DriveCommand(2.0, 10.0, 0.05, 0.0), 0.7 + 0.05 * k)
        modes = [f.value.mode for f in drain(rx)]
        assert modes[:2] == [Mode.DRIVE, Mode.DRIVE] and modes[-1] is Mode.SAFE_STOP
        assert sender.stats["watchdog_trips"] == 2
        # A flagged fault stops the car until cleared.
        sender.mark_state(1.0)
        sender.send(DriveCommand(2.0, 10.0, 0.05, 0.0), 1.0)
        sender.flag_fault("solver diverged")
        sender.mark_state(1.05)
        sender.send(DriveCommand(2.0, 10.0, 0.05, 0.0), 1.05)
        assert sender.fault_code is FaultCode.CONTROLLER_FAULT
        assert drain(rx)[-1].value.mode is Mode.SAFE_STOP
        sender.clear_fault()
        sender.mark_state(1.1)
        sender.send(DriveCommand(2.0, 10.0, 0.05, 0.0), 1.1)
        assert drain(rx)[-1].value.mode is Mode.DRIVE
        # Heartbeat carries mode and fault code.
        assert sender.send_status(1.1, solve_time_s=0.012, fallback_count=3)
        st = decode(rx.recv(timeout=0.0))
        assert st.name == STATUS_MESSAGE and st.value.mode is Mode.DRIVE
        assert st.value.fault is FaultCode.NONE and st.value.fallback_count == 3
    finally:
        sender.close()


def test_clock_jumping_back_sends_safe_stop_then_recovers(channel, rx, rack_map):
    sender = make_sender(channel, rack_map, send_rate_hz=50.0)
    try:
        sender.mark_state(10.0)
        sender.send(DriveCommand(1.0, 5.0, 0.0, 0.0), 10.0)
        sender.mark_state(2.0)  # clock went back
        assert sender.stats["time_jumps"] == 1
        sender.send(DriveCommand(1.0, 5.0, 0.0, 0.0), 2.0)
        sender.tick(2.02)
        modes = [f.value.mode for f in drain(rx)]
        assert modes == [Mode.DRIVE, Mode.SAFE_STOP, Mode.DRIVE]
    finally:
        sender.close()


def test_bus_shut_down_under_sender_recovers(channel, rx, rack_map, caplog):
    opened = []

    def factory(cfg, filters):
        bus = can.Bus(interface="virtual", channel=cfg.channel)
        opened.append(bus)
        return bus

    cfg = CanConfig(channel=channel, send_rate_hz=1000.0, reopen_initial_s=0.05, reopen_max_s=0.4)
    sender = CommandSender(cfg, rack_map=rack_map, bus_factory=factory)
    caplog.set_level(logging.INFO, logger="festgp.can")
    try:
        sender.mark_state(0.0)
        assert sender.send(DriveCommand(1.0, 5.0, 0.0, 0.0), 0.0)
        opened[-1].shutdown()  # the bus goes away under the sender
        results = []
        for k in range(1, 41):  # 10 ms steps for 0.4 s
            t = 0.01 * k
            sender.mark_state(t)
            results.append(sender.send(DriveCommand(1.0, 5.0, 0.0, 0.0), t))
        st = sender.stats
        assert results[0] is False and st["send_errors"] == 1
        assert st["reconnects"] == 1 and len(opened) == 2
        assert all(results[6:])  # reopened after the 0.05 s back-off
        assert st["frames_dropped"] == results.count(False)
        frames = drain(rx)
        assert frames[0].value.mode is Mode.DRIVE and len(frames) == 1 + sum(results)
        warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
        assert len(warnings) == 1 and "failed" in warnings[0].getMessage()
    finally:
        sender.close()
        for bus in opened:
            bus.shutdown()


class FlakyBus(can.BusABC):
    """A bus whose send raises while ``state['broken']`` (its factory fails while unplugged)."""

    def __init__(self, state, **kwargs):
        super().__init__(channel="flaky", **kwargs)
        self.ctl = state
        self.sent = []

    def send(self, msg, timeout=None):
        if self.ctl["broken"]:
            raise can.CanOperationError("Transmit buffer full")
        self.sent.append(msg)
        self.ctl["frames"].append(msg)

    def _recv_internal(self, timeout):
        return None, False


def test_fake_bus_errors_counted_backed_off_and_recovered(rack_map):
    state = {"broken": False, "unplugged": False, "frames": [], "opens": []}

    def factory(cfg, filters):
        state["opens"].append(now[0])
        if state["unplugged"]:
            raise OSError(19, "No such device")
        return FlakyBus(state)

    now = [0.0]
    cfg = CanConfig(interface="flaky", send_rate_hz=1000.0, reopen_initial_s=0.1, reopen_max_s=0.4)
    sender = CommandSender(cfg, rack_map=rack_map, bus_factory=factory)
    sender.mark_state(0.0)
    assert sender.send(DriveCommand(0.5, 3.0, 0.0, 0.0), 0.0)
    state["broken"], state["unplugged"] = True, True
    for k in range(1, 151):  # 1.5 s of failures at 100 Hz; must never raise
        now[0] = 0.01 * k
        sender.mark_state(now[0])
        assert sender.send(DriveCommand(0.5, 3.0, 0.0, 0.0), now[0]) is False
        sender.tick(now[0])
    st = sender.stats
    assert st["send_errors"] == 1 and st["open_errors"] >= 3
    gaps = np.diff(state["opens"][1:])  # reopen attempts back off: 0.1, 0.2, 0.4, 0.4 ...
    assert np.all(gaps >= 0.1 - 1e-9) and gaps[1] > gaps[0] and gaps.max() <= 0.4 + 0.011
    state["broken"], state["unplugged"] = False, False
    ok = []
    for k in range(151, 201):
        now[0] = 0.01 * k
        sender.mark_state(now[0])
        ok.append(sender.send(DriveCommand(0.5, 3.0, 0.0, 0.0), now[0]))
    assert any(ok) and all(ok[ok.index(True) :])
    assert sender.stats["reconnects"] == 1
    last = decode(state["frames"][-1])
    assert last.value.mode is Mode.DRIVE and last.value.speed_mps == pytest.approx(3.0)


def test_config_errors_are_raised_at_start_up(rack_map):
    with pytest.raises(ValueError, match="nosuch"):
        CommandSender(CanConfig(interface="nosuch", channel="x"), rack_map=rack_map)
    with pytest.raises(ValueError, match="send_rate_hz"):
        CanConfig(send_rate_hz=0.0)
    with pytest.raises(ValueError, match="unknown CAN setting"):
        CanConfig.from_mapping({"channel": "can0", "bitrat": 500000})
    assert CanConfig.from_mapping({"channel": "can1", "watchdog_s": 0.3}).watchdog_s == 0.3


def test_internal_errors_never_raise_and_log_once(channel, rack_map, caplog):
    sender = make_sender(channel, rack_map)
    caplog.set_level(logging.WARNING, logger="festgp.can")
    try:
        sender.mark_state(0.0)
        assert sender.send(object(), 0.0) is False  # not a DriveCommand
        assert sender.send(object(), 0.01) is False
        assert sender.stats["internal_errors"] == 2
        errors = [r for r in caplog.records if r.levelno >= logging.ERROR]
        assert len(errors) == 1 and "internal error" in errors[0].getMessage()
        assert sender.send(DriveCommand(0.0, 1.0, 0.0, 0.0), 0.02)  # still works
    finally:
        sender.close()


# --- feedback -------------------------------------------------------------------------------


def test_feedback_reader_decodes_and_maps_rack_to_bicycle_angle(channel, rack_map, car):
    reader = FeedbackReader(CanConfig(channel=channel), car, rack_map=rack_map)
    car_bus = can.Bus(interface="virtual", channel=channel)
    ch = car.params.chassis
    try:
        assert reader.poll(0.0) is None
        racks = [-0.025, -0.004, 0.0, 0.0101, 0.0299]
        foreign = encode_command(CarCommand(0.0, 0.0, 0.0, 0.0), 0).message
        for i, rack in enumerate(racks):
            car_bus.send(foreign)  # other traffic interleaved on the same bus
            car_bus.send(encode_feedback(FeedbackFrame(rack, (50.0, 51.0, 52.0, 53.0)), i).message)
        fb = reader.poll(0.1)
        assert reader.stats["other_ids"] == len(racks)
        assert fb is not None and fb is reader.latest and reader.stats["frames"] == len(racks)
        assert fb.rack_m == pytest.approx(racks[-1], abs=1e-5) and fb.time_s == 0.1
        want = float(car.ackermann.bicycle_angle(fb.rack_m, ch.track_width_m, ch.wheelbase_m))
        assert fb.steer_rad == pytest.approx(want, abs=1e-12)
        assert rack_map.rack_m(fb.steer_rad) == pytest.approx(fb.rack_m, abs=1e-6)
        assert fb.wheel_speed_mps[3] == pytest.approx(53.0 * ch.wheel_radius_m, rel=1e-3)
        # What the sender commands reads back as the same angle within the rack resolution.
        counter = len(racks)
        for steer in (-0.4, -0.1, 0.0, 0.07, 0.3):
            rack = rack_map.rack_m(steer)
            car_bus.send(encode_feedback(FeedbackFrame(rack, (0.0,) * 4), counter).message)
            counter += 1
            got = reader.poll(0.2)
            assert got.counter_status is CounterStatus.OK
            assert got.steer_rad == pytest.approx(steer, abs=5e-4)
        # Bad checksum: dropped and counted; a command frame on the same bus is skipped.
        good = encode_feedback(FeedbackFrame(0.01, (1.0,) * 4), counter).message
        corrupt = bytearray(good.data)
        corrupt[2] ^= 0x10
        bad = can.Message(arbitration_id=good.arbitration_id, data=corrupt, is_extended_id=False)
        car_bus.send(bad)
        car_bus.send(encode_command(CarCommand(0.0, 0.0, 0.0, 0.0), 0).message)
        before = reader.stats["frames"]
        assert reader.poll(0.3) is None and reader.stats["bad_checksum"] == 1
        assert reader.stats["frames"] == before and reader.latest is got
        # A repeated counter is stale data and dropped; a skip counts the frames lost.
        car_bus.send(good)
        car_bus.send(good)
        car_bus.send(encode_feedback(FeedbackFrame(0.02, (1.0,) * 4), counter + 4).message)
        fb = reader.poll(0.4)
        assert fb.counter == (counter + 4) % 16 and fb.counter_status is CounterStatus.SKIPPED
        assert reader.stats["frames"] == before + 2
        assert reader.stats["counter_repeats"] == 1 and reader.stats["frames_lost"] == 3
    finally:
        car_bus.shutdown()
        reader.close()


def test_can_package_is_ros_free():
    for path in (REPO / "festgp" / "can").glob("*.py"):
        text = path.read_text()
        assert "rclpy" not in text and "import ros" not in text, path
