"""The dashboard in Debian's headless Chromium (driven by Playwright; no browser downloads)."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from bioimp.runtime import bus as zbus
from schemas import keys
from schemas.description import RobotDescription
from schemas.messages import Ack, EStopReport, Gains, Tank
from schemas.presets import preset
from tests.services.supervisor.conftest import ROBOT, SECOND, Bus, Stack, same_gains
from tests.support import wait_until

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

playwright_api = pytest.importorskip("playwright.sync_api")
pytestmark = pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason="needs Debian's chromium")


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    with playwright_api.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser: object, stack: Stack, estop_released: None) -> Iterator[object]:
    """A page opened for each test, once no e-stop is latched: no test sees what another left
    on the page or in the stack, whatever order they run in."""
    context = browser.new_context(viewport={"width": 1600, "height": 1000})  # type: ignore[attr-defined]
    page = context.new_page()
    problems: list[str] = []
    page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.add_init_script(f"localStorage.setItem('bioimp.token', {stack.token!r})")
    page.goto(stack.url + "/", timeout=90_000)  # a loaded machine starts renderers slowly
    page.problems = problems
    yield page
    context.close()


@pytest.fixture(autouse=True)
def no_console_errors(page: object) -> Iterator[None]:
    yield
    problems = page.problems  # type: ignore[attr-defined]
    assert problems == [], problems


def samples(page: object) -> int:
    return int(page.evaluate("window.bioimpDashboard.samples"))  # type: ignore[attr-defined]


def plotted(page: object, joint: int) -> dict[str, object]:
    """What one joint's plots hold, and the telemetry frame they end with, read at one instant
    (the page's JS is single-threaded): points per strip, each series' last value and whether
    the strips were redrawn with it in view."""
    return page.evaluate(  # type: ignore[attr-defined,no-any-return]
        """(j) => {
            const d = window.bioimpDashboard;
            const [rad, nm, k] = d.plots[j];
            const last = (u, i) => u.data[i][u.data[i].length - 1];
            const f = d.plotted;
            // Redrawn with its last samples in view: the scales a setData gives them.
            const inView = (u) => u.scales.x.max >= last(u, 0) && u.data.slice(1).every(
                (ys) => u.scales.y.min <= ys[ys.length - 1] && ys[ys.length - 1] <= u.scales.y.max);
            return {
                drawn: [rad, nm, k].every(inView),
                points: Math.min(...[rad, nm, k].map((u) => u.data[0].length)),
                capacity: d.capacity,
                seq: f ? f.joint_state.seq : -1,
                plotted: [last(rad, 1), last(rad, 2), last(nm, 1), last(nm, 2), last(k, 1)],
                frame: f && [f.adaptation.q_desired[j], f.joint_state.position[j],
                             f.adaptation.feedforward[j], f.adaptation.torque[j],
                             f.adaptation.stiffness[j]],
            };
        }""",
        joint,
    )


def test_page_loads_and_plots_live_values(page: object, bus: Bus, tmp_path: Path) -> None:
    wait_until(lambda: samples(page) > 20, 60, "telemetry frames on the page")
    first = page.evaluate("window.bioimpDashboard.last.joint_state.seq")  # type: ignore[attr-defined]
    count = samples(page)
    wait_until(lambda: samples(page) > count + 20, 60, "more frames")
    assert page.evaluate("window.bioimpDashboard.last.joint_state.seq") > first  # type: ignore[attr-defined]
    # Each joint's uPlot strips hold the samples and end with the frame they were drawn from.
    for joint in range(7):
        wait_until(lambda j=joint: plotted(page, j)["points"] > 20, 60, f"joint {joint} plotted")
    before = [plotted(page, joint) for joint in range(7)]

    def took_more(j: int) -> bool:
        now = plotted(page, j)
        grew = now["points"] > before[j]["points"] or now["points"] == now["capacity"]  # type: ignore[operator]
        return grew and now["seq"] > before[j]["seq"]  # type: ignore[operator]

    wait_until(lambda: all(map(took_more, range(7))), 60, "the plots to take in more frames")
    for joint in range(7):
        strips = plotted(page, joint)
        assert strips["drawn"] and strips["plotted"] == strips["frame"], (joint, strips)
    # The readout and the frame it shows, read at one instant (the page's JS is single-threaded):
    # it shows that frame's position to 3 decimals, however fast the arm moves.
    shown, position = page.evaluate(  # type: ignore[attr-defined]
        """() => [document.querySelectorAll('.joint')[1].querySelector('[data-role="q"]')
                   .textContent, window.bioimpDashboard.shown.joint_state.position[1]]"""
    )
    assert abs(float(shown) - position) <= 0.0005 + 1e-9, (shown, position)
    wait_until(
        lambda: (
            page.locator('.pill[data-service="controller"]').get_attribute("data-alive")  # type: ignore[attr-defined]
            == "true"
        ),
        60,
        "controller shown alive",
    )
    wait_until(
        lambda: page.locator("#estop-state").inner_text() == "running",  # type: ignore[attr-defined]
        60,
        "the page to show the loop running",
    )
    # The loop's health as the robot side counts it: answered share and state->command latency.
    wait_until(
        lambda: (
            "% answered" in page.locator("#figures").inner_text()  # type: ignore[attr-defined]
            and "state→command p50" in page.locator("#figures").inner_text()  # type: ignore[attr-defined]
        ),
        30,
        "the robot side's loop figures on the page",
    )
    page.screenshot(path=str(tmp_path / "dashboard.png"))  # type: ignore[attr-defined]


def test_preset_button_changes_the_controllers_gains(page: object, bus: Bus) -> None:
    # A click before the page has chosen its robot is refused on the page (it once went out
    # as /robots/null/... and came back 404): wait for the gains, as an operator would.
    wait_until(lambda: page.locator("#gains-rev").inner_text() != "revision ?", 60, "gains loaded")  # type: ignore[attr-defined]
    before = bus.controller_gains()
    target = "disturbance" if same_gains(before, preset("sawing")) else "sawing"
    page.locator(f'button[data-preset="{target}"]').click()  # type: ignore[attr-defined]
    wait_until(
        lambda: same_gains(bus.controller_gains(), preset(target)), 10, f"{target} at controller"
    )
    assert bus.controller_gains().revision == before.revision + 1
    wait_until(
        lambda: (
            page.locator("#gains-rev").inner_text()  # type: ignore[attr-defined]
            == f"revision {before.revision + 1}"
        ),
        60,
        "the page to show the new revision",
    )


def test_invalid_field_shows_its_error_next_to_it(page: object, bus: Bus) -> None:
    wait_until(lambda: page.locator("#gains-rev").inner_text() != "revision ?", 60, "gains loaded")  # type: ignore[attr-defined]
    before = bus.controller_gains()
    page.locator('input[data-field="k_max"][data-index="2"]').fill("900")  # type: ignore[attr-defined]
    page.locator("#gains-apply").click()  # type: ignore[attr-defined]
    error = page.locator('[data-error-for="k_max"]')  # type: ignore[attr-defined]
    wait_until(lambda: "hard cap" in error.inner_text(), 60, "the k_max error next to the field")
    assert "invalid" in page.locator('input[data-field="k_max"][data-index="2"]').get_attribute(
        "class"
    )  # type: ignore[attr-defined]
    assert bus.controller_gains() == before
    # Chromium logs the 422 response itself ("Failed to load resource"); the page turned it
    # into field errors and raised nothing.
    page.problems[:] = [p for p in page.problems if "422" not in p]  # type: ignore[attr-defined]


def test_estop_button_engages_the_estop(page: object, bus: Bus) -> None:
    page.locator("#estop").click()  # type: ignore[attr-defined]
    wait_until(
        lambda: all(r.engaged for r in bus.estops().values()), 60, "e-stop latched everywhere"
    )
    wait_until(
        lambda: page.locator("#estop-state").inner_text() == "E-STOP ENGAGED",  # type: ignore[attr-defined]
        60,
        "the page to show the e-stop",
    )


def test_the_energy_tank_level_is_shown_and_kept_by_an_apply(page: object, bus: Bus) -> None:
    tank = page.locator("#tank")  # type: ignore[attr-defined]
    wait_until(lambda: tank.inner_text() == "energy tank: off", 60, "the tank shown off")
    with_tank = preset("sawing").model_copy(update={"tank": Tank(), "immediate": True})
    zbus_set(bus, with_tank)
    page.locator("#gains-reload").click()  # type: ignore[attr-defined]
    wait_until(lambda: tank.get_attribute("data-level") not in ("", None), 60, "a tank level")
    level = float(tank.get_attribute("data-level") or "nan")
    assert 0.0 <= level <= Tank().capacity_j and "J" in tank.inner_text()
    # The form does not show the tank; applying it must not switch the tank off.
    page.locator("#gains-apply").click()  # type: ignore[attr-defined]
    wait_until(
        lambda: (
            bus.controller_gains().revision > 0
            and page.locator("#gains-rev").inner_text()  # type: ignore[attr-defined]
            == f"revision {bus.controller_gains().revision}"
        ),
        60,
        "the apply acknowledged",
    )
    assert bus.controller_gains().tank == Tank()
    zbus_set(bus, preset("sawing"))


def zbus_set(bus: Bus, gains: Gains) -> None:
    """Set gains at the controller directly (the supervisor reconciles to them)."""
    replies = zbus.query(bus.session, keys.gains(ROBOT), Ack, gains, timeout=3.0)
    assert replies and replies[0].value is not None, replies


def test_a_401_asks_for_a_token_and_the_write_goes_through_with_it(
    browser: object, stack: Stack, bus: Bus, estop_released: None
) -> None:
    """A page with no token: the preset button's write gets 401, the page asks for a token
    (a prompt, answered here with the real one), keeps it and sends the write again."""
    context = browser.new_context()  # type: ignore[attr-defined]
    try:
        page = context.new_page()
        asked: list[str] = []

        def answer(dialog: object) -> None:
            asked.append(dialog.message)  # type: ignore[attr-defined]
            dialog.accept(stack.token)  # type: ignore[attr-defined]

        page.on("dialog", answer)
        page.goto(stack.url + "/", timeout=90_000)
        before = bus.controller_gains()
        target = "disturbance" if same_gains(before, preset("sawing")) else "sawing"
        page.locator(f'button[data-preset="{target}"]').click()
        # A Playwright wait: the sync API hands the prompt to `answer` only inside its calls.
        page.wait_for_function("localStorage.getItem('bioimp.token') !== null", timeout=30_000)
        wait_until(
            lambda: same_gains(bus.controller_gains(), preset(target)), 30, f"{target} applied"
        )
        assert len(asked) == 1 and "Authorization: Bearer" in asked[0], asked
        assert page.evaluate("localStorage.getItem('bioimp.token')") == stack.token
    finally:
        context.close()


def joint_names(bus: Bus, robot: str) -> list[str]:
    replies = zbus.query(bus.session, keys.description(robot), RobotDescription, timeout=3.0)
    return next(r.value.joint_names for r in replies if r.value is not None)


def shown(page: object) -> dict[str, object]:
    """The robot the page shows: joint card labels, gains and limits columns, the frame plotted."""
    return page.evaluate(  # type: ignore[attr-defined,no-any-return]
        """() => {
            const texts = (sel) => [...document.querySelectorAll(sel)].map((e) => e.textContent);
            const d = window.bioimpDashboard;
            return {
                robot: d.robot,
                labels: texts(".joint h3 span:first-child"),
                gains: texts("#gains-head th").slice(1),
                limits: texts("#limits-table thead th").slice(1),
                plotted: d.plotted && d.plotted.joint_state.name,
                points: d.plots.map((strips) => strips[0].data[0].length),
            };
        }"""
    )


@pytest.mark.usefixtures("second_robot")
def test_joints_come_from_the_description_and_the_selector_switches_robot(
    page: object, bus: Bus
) -> None:
    for robot, labels in (
        (ROBOT, ["S0", "S1", "E0", "E1", "W0", "W1", "W2"]),
        (SECOND, ["shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"]),
    ):
        names = joint_names(bus, robot)
        if robot == SECOND:
            page.select_option("#robot", SECOND)  # type: ignore[attr-defined]
        want = {"robot": robot, "labels": labels, "gains": labels, "limits": labels}

        def showing(names: list[str] = names, want: dict = want) -> bool:
            now = shown(page)
            drawn = now["plotted"] == names and min(now["points"] or [0]) > 20  # type: ignore[type-var]
            return drawn and {k: now[k] for k in want} == want

        wait_until(showing, 60, f"the page to plot {robot} with its joints")
    assert page.url.endswith(f"?robot={SECOND}")  # type: ignore[attr-defined]
    page.reload()  # type: ignore[attr-defined]
    wait_until(lambda: shown(page)["labels"] == labels, 60, f"{SECOND} shown after a reload")
    # E-STOP ALL engages both robots.
    page.locator("#estop-all").click()  # type: ignore[attr-defined]
    for robot in (ROBOT, SECOND):
        wait_until(
            lambda r=robot: all(
                rep.value.engaged
                for rep in zbus.query(bus.session, keys.estop(r), EStopReport, timeout=2.0)
                if rep.value is not None
            ),
            60,
            f"{robot} engaged by e-stop all",
        )
