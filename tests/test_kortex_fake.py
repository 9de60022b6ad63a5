"""The Kortex-compatible fake on its own: names, units and failure semantics of the real API."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.kortex import fake as kf
from spjctl.rate import SimClock

IP = "192.168.1.10"


def connect(arm: kf.FakeKortexArm, clock: SimClock, ip: str = IP):
    """The connection sequence of Kinova's examples, against the fake."""
    net = kf.FakeNetwork(clock)
    net.add(IP, arm)
    api = kf.make_api(net)
    transport = api.TCPTransport()
    router = api.RouterClient(transport, lambda e: None)
    transport.connect(ip, 10000)
    info = api.Session_pb2.CreateSessionInfo()
    info.username, info.password = "admin", "admin"
    info.session_inactivity_timeout = 10000
    info.connection_inactivity_timeout = 2000
    api.SessionManager(router).CreateSession(info)
    return api, api.BaseClient(router), api.BaseCyclicClient(router)


def speeds(api, values: list[float], ids: list[int] | None = None):
    msg = api.Base_pb2.JointSpeeds()
    for i, v in zip(ids if ids is not None else range(len(values)), values, strict=True):
        js = msg.joint_speeds.add()
        js.joint_identifier = i
        js.value = v
        js.duration = 0
    return msg


def make_arm(clock: SimClock, **kw) -> kf.FakeKortexArm:
    return kf.FakeKortexArm(clock, np.array([350.0, 180.0, 0.0]), np.array([36.0, 36.0, 48.0]), **kw)


def test_moves_until_stop_or_zero_in_degrees() -> None:
    clock = SimClock()
    arm = make_arm(clock)
    api, base, cyc = connect(arm, clock)
    base.SendJointSpeedsCommand(speeds(api, [20.0, -10.0, 0.0]))
    clock.sleep(1.0)
    fb = cyc.RefreshFeedback()
    # 350 + 20 = 370 -> 10 deg in [0, 360); 180 - 10 = 170
    assert [round(a.position, 4) for a in fb.actuators] == [10.0, 170.0, 0.0]
    assert [a.velocity for a in fb.actuators] == [20.0, -10.0, 0.0]
    clock.sleep(2.0)  # no new command: still moving
    assert cyc.RefreshFeedback().actuators[1].position == pytest.approx(150.0, abs=1e-4)
    base.SendJointSpeedsCommand(speeds(api, [0.0, 0.0, 0.0]))  # a zero command stops
    clock.sleep(1.0)
    assert cyc.RefreshFeedback().actuators[1].position == pytest.approx(150.0, abs=1e-4)
    base.SendJointSpeedsCommand(speeds(api, [0.0, 5.0, 0.0]))
    base.Stop()
    clock.sleep(1.0)
    assert cyc.RefreshFeedback().actuators[1].position == pytest.approx(150.0, abs=1e-4)
    assert arm.stop_count == 1
    assert arm.sessions == [
        {"username": "admin", "session_inactivity_timeout": 10000, "connection_inactivity_timeout": 2000}
    ]


def test_positions_are_float32_in_0_360() -> None:
    clock = SimClock()
    arm = make_arm(clock)
    api, base, cyc = connect(arm, clock)
    base.SendJointSpeedsCommand(speeds(api, [0.0, 0.0, -1.0]))
    clock.sleep(0.5)
    p = cyc.RefreshFeedback().actuators[2].position
    assert p == float(np.float32(359.5))  # -0.5 deg reads as 359.5
    js = api.Base_pb2.JointSpeeds().joint_speeds.add()
    js.value = 0.1  # protobuf float
    assert js.value == float(np.float32(0.1)) != 0.1


def test_missing_joint_is_sub_code_57_and_changes_nothing() -> None:
    clock = SimClock()
    arm = make_arm(clock)
    api, base, _ = connect(arm, clock)
    for bad in (speeds(api, [1.0, 1.0]), speeds(api, [1.0, 1.0, 1.0], ids=[1, 2, 3])):
        with pytest.raises(kf.KServerException) as e:
            base.SendJointSpeedsCommand(bad)
        assert e.value.get_error_sub_code() == 57
    assert np.all(arm.v == 0.0) and arm.speed_commands == []
    assert [r["error"] for r in arm.calls("SendJointSpeedsCommand")] == [57, 57]


def test_speed_above_limit_is_large_speed_60() -> None:
    clock = SimClock()
    arm = make_arm(clock)
    api, base, _ = connect(arm, clock)
    base.SendJointSpeedsCommand(speeds(api, [36.0, -36.0, 48.0]))  # at the limit: accepted
    with pytest.raises(kf.KServerException) as e:
        base.SendJointSpeedsCommand(speeds(api, [0.0, 0.0, 48.1]))
    assert e.value.get_error_sub_code() == 60
    assert list(arm.v) == [36.0, -36.0, 48.0]  # the refused command did not replace the last one


def test_wrong_servoing_mode_75_until_set() -> None:
    clock = SimClock()
    arm = make_arm(clock, servoing_mode=kf.LOW_LEVEL_SERVOING)
    api, base, _ = connect(arm, clock)
    with pytest.raises(kf.KServerException) as e:
        base.SendJointSpeedsCommand(speeds(api, [1.0, 0.0, 0.0]))
    assert e.value.get_error_sub_code() == 75
    base.SetServoingMode(api.Base_pb2.ServoingModeInformation(api.Base_pb2.SINGLE_LEVEL_SERVOING))
    base.SendJointSpeedsCommand(speeds(api, [1.0, 0.0, 0.0]))
    assert base.GetActuatorCount().count == 3


def test_fault_and_estop_brake_and_refuse_commands() -> None:
    for what, sub in (("fault_at_s", 22), ("estop_at_s", 25)):
        clock = SimClock()
        arm = make_arm(clock, **{what: 0.5})
        api, base, cyc = connect(arm, clock)
        base.SendJointSpeedsCommand(speeds(api, [0.0, 10.0, 0.0]))
        clock.sleep(1.0)
        # moved 0.5 s at 10 deg/s, then braked at the fault
        assert cyc.RefreshFeedback().actuators[1].position == pytest.approx(185.0, abs=1e-4)
        with pytest.raises(kf.KServerException) as e:
            base.SendJointSpeedsCommand(speeds(api, [0.0, 10.0, 0.0]))
        assert e.value.get_error_sub_code() == sub
        assert cyc.RefreshFeedback().base.active_state == kf.Common_pb2.ARMSTATE_IN_FAULT == 4
        with pytest.raises(kf.KServerException) as e:  # braked already: "not moving"
            base.Stop()
        assert e.value.get_error_sub_code() == kf.ROBOT_NOT_MOVING == 19
        assert arm.stop_count == 1 and arm.calls("Stop")[0]["error"] == 19


def test_stall_beyond_timeout_ms_raises_the_futures_timeout_error() -> None:
    from concurrent.futures import TimeoutError as FutureTimeout

    clock = SimClock()
    arm = make_arm(clock)
    api, _, cyc = connect(arm, clock)
    opts = api.RouterClientSendOptions()
    opts.timeout_ms = 100
    arm.stall_next_call(0.05)
    cyc.RefreshFeedback(options=opts)  # slow but in time
    assert clock.now() == pytest.approx(0.05)
    arm.stall_next_call(5.0)
    with pytest.raises(FutureTimeout):  # the stub's future.result(timeout), not a KServerException
        cyc.RefreshFeedback(options=opts)
    assert clock.now() == pytest.approx(0.15)  # gave up after timeout_ms
    assert arm.record[-1] == {"t": pytest.approx(0.15), "method": "RefreshFeedback", "ok": False,
                              "timed_out": True, "timeout_ms": 100}


def test_dropped_connection_keeps_moving_and_reaches_nothing() -> None:
    clock = SimClock()
    arm = make_arm(clock, drop_at_s=1.0)
    api, base, _ = connect(arm, clock)
    base.SendJointSpeedsCommand(speeds(api, [0.0, 10.0, 0.0]))
    clock.sleep(2.0)
    with pytest.raises(ConnectionResetError):  # the socket's error, re-raised by RouterClient.send
        base.Stop()
    assert arm.stop_count == 0 and arm.v[1] == 10.0  # the pessimistic case the adapter must report
    assert arm.positions_deg()[1] == pytest.approx(200.0, abs=1e-4)


def test_unreachable_address_times_out_on_the_clock() -> None:
    clock = SimClock()
    net = kf.FakeNetwork(clock)
    net.add(IP, make_arm(clock))
    with pytest.raises(TimeoutError):
        net.probe("10.0.0.99", 10000, 2.0)
    assert clock.now() == 2.0
    net.probe(IP, 10000, 2.0)  # answers at once
    assert clock.now() == 2.0


def test_journal_records_every_call(tmp_path) -> None:
    import json

    clock = SimClock()
    j = tmp_path / "j.jsonl"
    arm = make_arm(clock, journal=j)
    api, base, _ = connect(arm, clock)
    base.SendJointSpeedsCommand(speeds(api, [1.0, 2.0, 3.0]))
    base.Stop()
    with pytest.raises(kf.KServerException):
        base.Stop()  # 19: not moving any more; recorded too
    lines = [json.loads(x) for x in j.read_text().splitlines()]
    assert [x["method"] for x in lines] == ["CreateSession", "SendJointSpeedsCommand", "Stop", "Stop"]
    assert lines[1]["speeds_deg"] == [[0, 1.0], [1, 2.0], [2, 3.0]]
    assert lines[2]["ok"] is True and lines[2]["state"] == "ARMSTATE_SERVOING_READY"
    assert lines[3]["ok"] is False and lines[3]["error"] == 19


def test_arm_state_is_the_common_pb2_enum() -> None:
    clock = SimClock()
    arm = make_arm(clock)
    api, base, cyc = connect(arm, clock)
    st = cyc.RefreshFeedback().base.active_state
    assert st == kf.Common_pb2.ARMSTATE_SERVOING_READY == 7 and kf.ArmState.Name(st) == "ARMSTATE_SERVOING_READY"
    assert kf.ArmState.Value("ARMSTATE_IN_FAULT") == 4
    with pytest.raises(ValueError):  # as protobuf's EnumTypeWrapper
        kf.ArmState.Name(42)
    arm.estop()
    assert cyc.RefreshFeedback().base.active_state == kf.ARMSTATE_IN_FAULT
    base.ClearFaults()  # an e-stop is not cleared by ClearFaults
    with pytest.raises(kf.KServerException) as e:
        base.SendJointSpeedsCommand(speeds(api, [0.0, 1.0, 0.0]))
    assert e.value.get_error_sub_code() == 25


def test_close_session_without_a_session_is_harmless() -> None:
    clock = SimClock()
    arm = make_arm(clock)
    net = kf.FakeNetwork(clock)
    net.add(IP, arm)
    api = kf.make_api(net)
    transport = api.TCPTransport()
    router = api.RouterClient(transport, lambda e: None)
    api.SessionManager(router).CloseSession()  # never connected, no session: nothing raised
    transport.connect(IP, 10000)
    sm = api.SessionManager(router)
    sm.CloseSession()  # connected, no session: the arm answers INVALID_SESSION, the manager swallows it
    assert arm.calls("CloseSession") == [{"t": 0.0, "method": "CloseSession", "ok": False, "error": 12}]
    router.SetActivationStatus(False)
    sm.CloseSession()  # a deactivated router: still nothing raised


def test_session_callback_fires_after_the_inactivity_timeout_without_answers() -> None:
    from concurrent.futures import TimeoutError as FutureTimeout

    clock = SimClock()
    arm = make_arm(clock, silence_at_s=1.0)
    net = kf.FakeNetwork(clock)
    net.add(IP, arm)
    api = kf.make_api(net)
    transport = api.TCPTransport()
    router = api.RouterClient(transport, lambda e: None)
    transport.connect(IP, 10000)
    fired: list[float] = []
    sm = api.SessionManager(router, lambda: fired.append(clock.now()))
    info = api.Session_pb2.CreateSessionInfo()
    info.username, info.password = "admin", "admin"
    info.session_inactivity_timeout, info.connection_inactivity_timeout = 300, 2000
    sm.CreateSession(info)
    cyc = api.BaseCyclicClient(router)
    for _ in range(9):  # answered every 0.1 s up to 0.9 s: the session is alive
        clock.sleep(0.1)
        cyc.RefreshFeedback()
    assert fired == []
    opts = api.RouterClientSendOptions()
    opts.timeout_ms = 1000
    clock.sleep(0.2)
    with pytest.raises(FutureTimeout):  # silent since 1.0 s: waits 1 s for nothing
        cyc.RefreshFeedback(options=opts)
    # last answer at 0.9 s: the callback fires 0.3 s later, and every 0.3 s after that, while the
    # call waits (1.1 -> 2.1 s; the one due at 2.1 s is not yet overdue when the wait ends)
    assert fired == pytest.approx([1.2, 1.5, 1.8], abs=1e-6)
    assert clock.now() == pytest.approx(2.1, abs=1e-6)
