"""`bioimp up` as a subprocess: the whole live stack, one command, and nothing left behind."""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
import zenoh
from pydantic import ValidationError

from bioimp.ops.process import pair_placement
from bioimp.ops.secure import CONFIG, ROUTER_RUST_LOG
from bioimp.ops.up import SHUTDOWN_STAGES, UpSettings, add_arguments, plan
from bioimp.runtime.bus import open_session, query, subscribe
from bioimp.runtime.cli import settings_from_args
from bioimp.runtime.rejects import RejectCounter
from bioimp.runtime.settings import ServiceSettings
from schemas import keys
from schemas.description import BAXTER_ARMS
from schemas.messages import Gains
from schemas.presets import preset
from schemas.status import ControllerStatus, RobotStatus
from tests.services.ros2_gateway.conftest import NO_ROS2, find_ros2_python
from tests.support import Proc, free_port, gone, on_free_port, wait_until

ROBOT = "baxter-left"


def parse_up(*argv: str) -> UpSettings:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return settings_from_args(UpSettings, parser.parse_args(list(argv)))


def started_pids(output: str) -> dict[str, int]:
    """The newest pid of every service, from the launcher's `name: (re)started (pid N)` lines."""
    return {
        name: int(pid)
        for name, pid in re.findall(r"^([\w-]+): (?:re)?started \(pid (\d+)\)", output, re.M)
    }


def thread_cpus(pid: int) -> set[frozenset[int]]:
    """The CPU sets of every thread of a process (one set if they all agree)."""
    return {frozenset(os.sched_getaffinity(int(tid))) for tid in os.listdir(f"/proc/{pid}/task")}


def samples_received(port: int) -> dict[str, int]:
    """The supervisor's count of telemetry samples received per stream (its /metrics)."""
    text = httpx.get(f"http://127.0.0.1:{port}/api/v1/metrics", timeout=30).text
    found = re.findall(
        rf'^bioimp_supervisor_samples_received_total\{{robot="{ROBOT}",stream="(\w+)"\}} (\d+)',
        text,
        re.M,
    )
    return {stream: int(count) for stream, count in found}


def controller_gains(session: zenoh.Session) -> Gains | None:
    replies = query(session, keys.gains(ROBOT), Gains, timeout=1.0)
    return next((r.value for r in replies if r.value is not None), None)


def same_gains(actual: Gains | None, expected: Gains) -> bool:
    ignore = {"revision", "expected_revision"}
    return actual is not None and actual.model_dump(exclude=ignore) == expected.model_dump(
        exclude=ignore
    )


def wait_torque_mode(session: zenoh.Session, robot_id: str = ROBOT) -> None:
    """Until the robot side reports applying the controller's commands."""
    robot: list[RobotStatus] = []
    subscriber = subscribe(
        session, keys.status(robot_id, "robot"), RobotStatus,
        lambda m, _s: robot.append(m), RejectCounter("test"),
    )  # fmt: skip
    try:
        wait_until(
            lambda: robot and robot[-1].mode == "torque" and robot[-1].answered_pct,
            90,
            f"the sim applying {robot_id}'s controller's commands",
        )
    finally:
        subscriber.undeclare()


def test_the_backend_swaps_the_robot_side_and_the_controllers_clock_only() -> None:
    sim = plan(parse_up("--state-dir", "/tmp/x"))
    gateway = plan(parse_up("--state-dir", "/tmp/x", "--backend", "gateway"))
    assert [s.name for s in sim.services] == [s.name for s in gateway.services]
    for a, b in zip(sim.services, gateway.services, strict=True):
        if a.name == "controller":
            # Baxter's states arrive at ~100 Hz: the law ticks on its own 1 kHz timer there.
            assert b.argv == [*a.argv[:6], "--clock", "internal", *a.argv[6:]]
        else:
            assert (a.argv == b.argv) == (a.name != "robot"), a.name
    robot_argv = next(s.argv for s in sim.services if s.name == "robot")
    assert robot_argv[3:8] == ["sim", "--clock", "realtime", "--scenario", "sawing"]
    presets = {
        scenario: next(
            s.argv
            for s in plan(parse_up("--scenario", scenario)).services
            if s.name == "controller"
        )
        for scenario in ("none", "disturbance", "sawing")
    }
    assert {k: v[v.index("--preset") + 1] for k, v in presets.items()} == {
        "none": "sawing",
        "disturbance": "disturbance",
        "sawing": "sawing",
    }
    assert "recorder" in [s.name for s in plan(parse_up("--record", "/tmp/x/run.mcap")).services]


def test_bioimp_up_runs_heals_and_stops_the_whole_stack(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    state = tmp_path / "state"

    def start(router_port: int) -> tuple[str, int, Proc]:
        router, port = f"tcp/127.0.0.1:{router_port}", free_port()
        up = procs(
            "up", "--router", router, "--port", str(port), "--state-dir", str(state),
            "--record", str(tmp_path / "run.mcap"), name="up",
        )  # fmt: skip
        up.wait_output("All services healthy", timeout=180)  # PortTaken if either was taken
        return router, port, up

    # All services healthy, and the dashboard answers.
    router, port, up = on_free_port(start)
    assert f"http://127.0.0.1:{port}/" in up.output
    assert str(state / "supervisor" / "tokens") in up.output
    page = httpx.get(f"http://127.0.0.1:{port}/", timeout=30)
    assert page.status_code == 200 and "<html" in page.text.lower()

    with open_session(ServiceSettings(connect=[router]), wait_s=10) as session:
        # The loop is closed: the controller commands and the sim applies torques.
        statuses: dict[str, ControllerStatus | RobotStatus] = {}
        rejects = RejectCounter("test")
        subscribers = [
            subscribe(session, keys.status(ROBOT, "controller"), ControllerStatus,
                      lambda m, _s: statuses.__setitem__("controller", m), rejects),
            subscribe(session, keys.status(ROBOT, "robot"), RobotStatus,
                      lambda m, _s: statuses.__setitem__("robot", m), rejects),
        ]  # fmt: skip
        wait_until(
            lambda: (
                getattr(statuses.get("controller"), "commands", 0) > 0
                and getattr(statuses.get("robot"), "mode", None) == "torque"
            ),
            60,
            "controller commanding and the sim in torque mode",
        )

        # The placement: the real-time pair's every thread on the pair's CPU, the rest apart.
        pair_cpus, other_cpus = pair_placement()
        if pair_cpus is not None:
            pids = started_pids(up.output)
            for name in ("robot", "controller"):
                assert thread_cpus(pids[name]) == {pair_cpus}, name
            for name in ("router", "supervisor", "recorder"):
                assert thread_cpus(pids[name]) == {other_cpus}, name

        # The supervisor takes the <= 50 Hz telemetry keys, never the 1 kHz streams: at most
        # one sample in 20 of the sim's steps reaches it (plus one in flight at each end).
        # The sim's step count comes in a 1 Hz status: the window counted in steps must contain
        # the one counted in samples, so the last count is read from a status published after
        # the last sample count (two statuses on: the next may have left before it).
        def steps(newer_by: int = 0) -> int:
            seen = statuses["robot"].seq
            status = wait_until(
                lambda: (s := statuses["robot"]).seq >= seen + newer_by and s, 10, "a sim status"
            )
            assert isinstance(status, RobotStatus)
            return status.steps

        steps_before = steps()
        before = samples_received(port)
        wait_until(lambda: steps() > steps_before + 2000, 60, "2000 more steps")
        after = samples_received(port)
        steps_after = steps(newer_by=2)
        for stream in ("joint_state", "adaptation"):
            received = after[stream] - before[stream]
            assert 0 < received <= (steps_after - steps_before) / 20 + 2, (stream, received)

        # A preset applied over HTTP takes effect on the controller (asked over Zenoh).
        assert same_gains(controller_gains(session), preset("sawing"))
        token = (state / "supervisor" / "tokens").read_text().split()[-1].split(":", 1)[1]
        applied = httpx.post(
            f"http://127.0.0.1:{port}/api/v1/robots/{ROBOT}/gains/preset/disturbance",
            headers={"Authorization": f"Bearer {token}"},
            timeout=30,
        )
        assert applied.status_code == 200, applied.text
        gains = controller_gains(session)
        assert same_gains(gains, preset("disturbance")) and gains is not None
        assert gains.revision == applied.json()["revision"]

        # kill -9 the controller: restarted by `up`, its gains restored by the supervisor.
        controller = started_pids(up.output)["controller"]
        os.kill(controller, signal.SIGKILL)
        wait_until(lambda: "controller: restarted" in up.output, 60, "controller restarted")
        assert "controller: exited (killed by SIGKILL)" in up.output
        wait_until(
            lambda: same_gains(controller_gains(session), preset("disturbance")),
            120,
            "the restarted controller to get the disturbance gains back",
        )
        for subscriber in subscribers:
            subscriber.undeclare()

    # Ctrl-C: everything stops, robot side first, and no process is left.
    pids = started_pids(up.output)
    assert set(pids) == {"router", "robot", "controller", "supervisor", "recorder"}
    up.signal(signal.SIGINT)
    up.popen.wait(timeout=15)
    assert up.popen.returncode == 0, up.output[-3000:]
    stopped = re.findall(r"^(\w+): stopped", up.output, re.M)
    assert stopped == ["robot", "controller", "supervisor", "recorder", "router"], up.output
    assert all(gone(pid) for pid in pids.values()), up.output[-3000:]
    assert (tmp_path / "run.mcap").stat().st_size > 0


def test_the_ros2_backend_adds_the_emulated_arm_in_a_namespace_of_its_own() -> None:
    sim = plan(parse_up("--state-dir", "/tmp/x"))
    ros2 = plan(parse_up("--state-dir", "/tmp/x", "--backend", "ros2"))
    argv = {s.name: s.argv for s in ros2.services}
    assert list(argv) == ["router", "arm", "arm_watchdog", "robot", "controller", "supervisor"]
    assert (
        ros2.expected_health
        == sim.expected_health
        == tuple(keys.health("baxter-left", side) for side in ("robot", "controller", "supervisor"))
    ), "the emulated arm and its watchdog are ROS processes: no bus health token"
    assert argv["robot"][3:6] == ["ros2-gateway", "--namespace", "/bioimp_emulator"]
    assert argv["arm"][1:] == [
        "-m", "services.ros2_gateway.emulator", "--ros-args", "-r", "__ns:=/bioimp_emulator",
    ]  # fmt: skip
    assert "--clock" in argv["controller"] and "internal" in argv["controller"]
    stages = {s.name: s.stage for s in ros2.services}
    assert stages["robot"] < stages["arm"] == stages["arm_watchdog"] < stages["router"]
    external = plan(parse_up("--state-dir", "/tmp/x", "--backend", "ros2", "--external-arm"))
    argv = {s.name: s.argv for s in external.services}
    assert list(argv) == ["router", "robot", "controller", "supervisor"]
    assert "--namespace" not in argv["robot"]


def test_bioimp_up_ros2_drives_the_emulated_arm_and_stops_robot_side_first(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    python = find_ros2_python()
    if python is None:
        pytest.skip(NO_ROS2)
    router = f"tcp/127.0.0.1:{free_port()}"
    env = {"ROS_DOMAIN_ID": str(os.getpid() % 100 + 101), "ROS_LOG_DIR": str(tmp_path / "ros")}
    up = procs(
        "up", "--backend", "ros2", "--ros2-python", python, "--router", router,
        "--port", str(free_port()), "--state-dir", str(tmp_path / "state"), name="up", env=env,
    )  # fmt: skip
    up.wait_output("All services healthy", timeout=240)
    with open_session(ServiceSettings(connect=[router]), wait_s=10) as session:
        robot: list[RobotStatus] = []
        subscriber = subscribe(
            session, keys.status(ROBOT, "robot"), RobotStatus,
            lambda m, _s: robot.append(m), RejectCounter("test"),
        )  # fmt: skip
        try:  # the controller's efforts reach the emulated arm through the ROS 2 gateway
            wait_until(
                lambda: robot and robot[-1].mode == "torque" and robot[-1].commands_forwarded,
                120, "the ROS 2 gateway forwarding the controller's commands",
            )  # fmt: skip
            assert robot[-1].backend == "ros2" and robot[-1].ros_connected
        finally:
            subscriber.undeclare()
    pids = started_pids(up.output)
    assert set(pids) == {"router", "arm", "arm_watchdog", "robot", "controller", "supervisor"}
    up.signal(signal.SIGINT)
    up.popen.wait(timeout=15)
    assert up.popen.returncode == 0, up.output[-3000:]
    # The robot side is signalled first; each stage gets what is left of up's 3 s budget, so
    # on a loaded machine a slow one may be killed (up's contract), but none may crash.
    assert "stopping, in this order: robot, " in up.output, up.output[-3000:]
    stopped = re.findall(r"^(\w+): stopped", up.output, re.M)
    assert sorted(stopped) == sorted(pids), up.output[-3000:]
    assert "SIGABRT" not in up.output and "SIGSEGV" not in up.output, up.output[-3000:]
    assert all(gone(pid) for pid in pids.values()), up.output[-3000:]
    # The gateway zeroed the arm on its way out: the emulated forward controller took it.
    assert "ros2 gateway ready" in (tmp_path / "state" / "logs" / "robot.log").read_text()


@pytest.mark.parametrize(
    ("backend", "python_flag", "needs"),
    [("ros2", "--ros2-python", "ROS 2"), ("gateway", "--ros-python", "ROS 1")],
)
def test_a_ros_backend_without_its_ros_stops_before_starting_anything(
    tmp_path: Path, backend: str, python_flag: str, needs: str
) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "bioimp.cli", "up", "--backend", backend,
         python_flag, str(tmp_path / "no-python"), "--state-dir", str(tmp_path),
         "--router", f"tcp/127.0.0.1:{free_port()}", "--port", str(free_port())],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert result.returncode == 3, result.stdout + result.stderr
    assert f"needs a Python with {needs}" in result.stderr
    assert "started" not in result.stdout


def test_bioimp_up_on_one_cpu_pins_nothing_and_closes_the_loop(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    router = f"tcp/127.0.0.1:{free_port()}"
    up = procs(
        "up", "--router", router, "--port", str(free_port()),
        "--state-dir", str(tmp_path / "state"), name="up", prefix=["taskset", "-c", "0"],
    )  # fmt: skip
    up.wait_output("All services healthy", timeout=180)
    pids = started_pids(up.output)
    assert set(pids) == {"router", "robot", "controller", "supervisor"}
    for name, pid in pids.items():
        assert thread_cpus(pid) == {frozenset({0})}, name
    with open_session(ServiceSettings(connect=[router]), wait_s=10) as session:
        wait_torque_mode(session)
    up.signal(signal.SIGINT)
    up.popen.wait(timeout=15)
    assert up.popen.returncode == 0, up.output[-3000:]


def test_secure_runs_every_service_over_tls_with_its_own_certificate() -> None:
    plain = plan(parse_up("--state-dir", "/tmp/x", "--placement", "free"))
    secure = plan(parse_up("--state-dir", "/tmp/x", "--secure"))
    assert secure.tls_dir == Path("/tmp/x/tls") and secure.router == "tls/127.0.0.1:7447"
    for before, after in zip(plain.services, secure.services, strict=True):
        argv = after.argv
        config = argv[argv.index("--zenoh-config") + 1]
        assert config == f"/tmp/x/tls/{after.name}/zenoh.json5", after.name
        endpoint = argv[argv.index("--listen" if after.name == "router" else "--connect") + 1]
        assert endpoint == "tls/127.0.0.1:7447", after.name
        assert "--mode" not in argv and after.cpus is None, "no direct link beside the ACL"
        # Otherwise the same command line.
        assert [w.replace("tcp/", "tls/") for w in before.argv] == [
            w for w in argv if w != "--zenoh-config" and w != config
        ], after.name
    router = secure.services[0]
    assert router.env == {"RUST_LOG": ROUTER_RUST_LOG}


def test_bioimp_up_secure_closes_the_loop_over_mutual_tls_and_the_acl(
    procs: Callable[..., Proc], tmp_path: Path
) -> None:
    state = tmp_path / "state"
    router, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    up = procs(
        "up", "--secure", "--router", router, "--port", str(port), "--state-dir", str(state),
        name="up",
    )  # fmt: skip
    up.wait_output("All services healthy", timeout=180)
    tls_router = router.replace("tcp/", "tls/")
    assert f"mutual TLS + access control on {tls_router}" in up.output
    assert set(started_pids(up.output)) == {"router", "robot", "controller", "supervisor"}

    def as_identity(name: str) -> ServiceSettings:
        return ServiceSettings(connect=[tls_router], zenoh_config=state / "tls" / name / CONFIG)

    # Plain TCP finds nothing to talk to: the router listens on TLS only.
    with pytest.raises(ConnectionError):
        open_session(ServiceSettings(connect=[router]), wait_s=0.5).close()
    with open_session(as_identity("operator"), wait_s=10) as session:
        wait_torque_mode(session)
        # The operator's certificate reads, but may not ask the controller for its gains ...
        assert controller_gains(session) is None
    # ... the supervisor may: a preset over HTTP reaches the controller.
    token = (state / "supervisor" / "tokens").read_text().split()[-1].split(":", 1)[1]
    applied = httpx.post(
        f"http://127.0.0.1:{port}/api/v1/robots/{ROBOT}/gains/preset/disturbance",
        headers={"Authorization": f"Bearer {token}"},
        timeout=30,
    )
    assert applied.status_code == 200, applied.text
    # A client without a certificate is refused, and the router's log says so.
    config = json.loads((state / "tls" / "operator" / CONFIG).read_text())
    for field in ("connect_certificate", "connect_private_key", "enable_mtls"):
        del config["transport"]["link"]["tls"][field]
    (tmp_path / "no-cert.json5").write_text(json.dumps(config))
    no_cert = ServiceSettings(connect=[tls_router], zenoh_config=tmp_path / "no-cert.json5")
    with pytest.raises(ConnectionError):
        open_session(no_cert, wait_s=0.5).close()
    wait_until(
        lambda: "peer sent no certificates" in (state / "logs" / "router.log").read_text(),
        10,
        "the router to log the peer without a certificate",
    )
    up.signal(signal.SIGINT)
    up.popen.wait(timeout=15)
    assert up.popen.returncode == 0, up.output[-3000:]


TWO_ARMS = ",".join(BAXTER_ARMS)


def test_two_arms_run_one_sim_and_a_controller_per_arm() -> None:
    two = plan(parse_up("--state-dir", "/tmp/x", "--robots", TWO_ARMS))
    by_name = {s.name: s for s in two.services}
    assert list(by_name) == [
        "router", "robot", "controller-baxter-left", "controller-baxter-right", "supervisor",
    ]  # fmt: skip
    sim = by_name["robot"].argv
    assert sim[3:10] == ["sim", "--clock", "realtime", "--scenario", "none", "--robots", TWO_ARMS]
    assert "--robot" not in sim
    one = {s.name: s.argv for s in plan(parse_up("--state-dir", "/tmp/x")).services}
    for arm in BAXTER_ARMS:
        controller = by_name[f"controller-{arm}"]
        expected = [w.replace("sawing", "disturbance") for w in one["controller"]]
        assert controller.argv == [w.replace(ROBOT, arm) for w in expected]
        assert controller.stage == SHUTDOWN_STAGES["controller"]
    assert by_name["supervisor"].argv == one["supervisor"]
    assert set(two.expected_health) == {
        *(keys.health(arm, side) for arm in BAXTER_ARMS for side in ("robot", "controller")),
        keys.health(ROBOT, "supervisor"),
    }
    disturbance = plan(parse_up("--robots", TWO_ARMS, "--scenario", "disturbance")).services
    assert disturbance[1].argv[7] == "disturbance"
    for refused in (
        {"robots": "baxter-left,panda"},
        {"robots": "baxter-left,baxter-left"},
        {"robots": TWO_ARMS, "scenario": "sawing"},
        {"robots": TWO_ARMS, "robot": ROBOT},
        {"robots": TWO_ARMS, "backend": "ros2"},
    ):
        with pytest.raises(ValidationError):
            UpSettings(**refused)


def test_two_arms_on_baxter_run_one_gateway_for_both_limbs() -> None:
    two = plan(parse_up("--state-dir", "/tmp/x", "--robots", TWO_ARMS, "--backend", "gateway"))
    by_name = {s.name: s for s in two.services}
    assert list(by_name) == [
        "router", "robot", "controller-baxter-left", "controller-baxter-right", "supervisor",
    ]  # fmt: skip
    gateway = by_name["robot"].argv
    assert gateway[3:6] == ["gateway", "--robots", TWO_ARMS] and "--robot" not in gateway
    for arm in BAXTER_ARMS:  # they tick on their own clock: the robot reports at 100 Hz
        argv = by_name[f"controller-{arm}"].argv
        assert argv[argv.index("--clock") + 1] == "internal" and arm in argv


def test_bioimp_up_runs_both_arms_in_one_sim(procs: Callable[..., Proc], tmp_path: Path) -> None:
    state = tmp_path / "state"
    router, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    up = procs(
        "up", "--robots", TWO_ARMS, "--router", router, "--port", str(port),
        "--state-dir", str(state), name="up",
    )  # fmt: skip
    up.wait_output("All services healthy", timeout=180)
    for arm in BAXTER_ARMS:
        assert f"{arm}/robot: healthy" in up.output and f"{arm}/controller: healthy" in up.output
    pids = started_pids(up.output)
    # One sim process for both arms, a controller each.
    assert set(pids) == {"router", "robot", "supervisor", *(f"controller-{a}" for a in BAXTER_ARMS)}
    token = (state / "supervisor" / "tokens").read_text().split()[-1].split(":", 1)[1]

    def robots() -> dict[str, dict[str, bool]]:
        reply = httpx.get(
            f"http://127.0.0.1:{port}/api/v1/robots",
            headers={"Authorization": f"Bearer {token}"},
            timeout=30,
        )
        return {r["robot"]: r["services"] for r in reply.json()}

    wait_until(
        lambda: all(
            robots().get(arm, {}).get("robot") and robots().get(arm, {}).get("controller")
            for arm in BAXTER_ARMS
        ),
        60,
        "both robots alive through the supervisor",
    )
    with open_session(ServiceSettings(connect=[router]), wait_s=10) as session:
        for arm in BAXTER_ARMS:
            wait_torque_mode(session, arm)
    up.signal(signal.SIGINT)
    up.popen.wait(timeout=15)
    assert up.popen.returncode == 0, up.output[-3000:]
    stopped = re.findall(r"^([\w-]+): stopped", up.output, re.M)
    assert stopped[0] == "robot" and stopped[3:] == ["supervisor", "router"], stopped
    assert set(stopped[1:3]) == {f"controller-{a}" for a in BAXTER_ARMS}, "one stage, together"
    assert all(gone(pid) for pid in pids.values()), up.output[-3000:]
