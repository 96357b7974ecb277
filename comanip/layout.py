"""The Foxglove layout for ``comanip view`` and the MCAP recordings: the 3D scene, the press
forces, the grasp stretch, the robots' MPC rates and localization, the task table, the event log
and the operator's carry and cancel buttons. Built with foxglove-sdk's layout types for a
fleet's robot ids; ``comanip view --write-layout FILE`` writes it, and
``deploy/foxglove/comanip.json`` is the thesis fleet's (a test checks it matches)."""

from __future__ import annotations

import json
from collections.abc import Sequence

import foxglove.layouts as fl

from comanip.scene import SITE_FRAME


def _plot(title: str, robots: Sequence[str], field: str) -> fl.PlotPanel:
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"/robots/{r}/state.{field}", label=r) for r in robots],
            show_legend=True,
        ),
    )


def build_layout(robots: Sequence[str]) -> fl.Layout:
    scene = fl.ThreeDeePanel(
        title="fleet",
        config=fl.ThreeDeeConfig(
            follow_tf=SITE_FRAME,
            fixed_frame=SITE_FRAME,
            follow_mode="follow-none",
            layers={"grid": fl.BaseRendererGridLayerSettings()},
            topics={
                "/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                "/map/obstacles": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                # The site map: occupied cells dark, free ones light (nav2's 0..100).
                "/map": fl.BaseRendererGridTopicSettings(
                    visible=True,
                    color_mode="gradient",
                    color_field="occupancy",
                    gradient=("#e0e0e0ff", "#202020ff"),
                    min_value=0.0,
                    max_value=100.0,
                ),
            },
        ),
    )
    carry_example = json.dumps({"object": "box1", "x": 1.2, "y": 0.6, "yaw": 0.5})
    plots = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(content=_plot("press force [N]", robots, "press_force_n")),
            fl.SplitItem(content=_plot("measured push [N]", robots, "measured_push_n")),
            fl.SplitItem(content=_plot("grasp stretch [m]", robots, "inter_grasp_m")),
            fl.SplitItem(content=_plot("MPC rate [Hz]", robots, "mpc_rate_hz")),
            fl.SplitItem(
                content=fl.StateTransitionsPanel(
                    title="mode",
                    config=fl.StateTransitionsConfig(
                        paths=[
                            fl.StateTransitionsSeries(value=f"/robots/{r}/state.mode", label=r)
                            for r in robots
                        ]
                    ),
                )
            ),
            fl.SplitItem(content=_plot("localization sigma [m]", robots, "position_sigma_m")),
        ],
    )
    operator = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                proportion=2,
                content=fl.TablePanel(
                    title="tasks", config=fl.TableConfig(topic_path="/tasks.tasks")
                ),
            ),
            fl.SplitItem(
                proportion=2,
                content=fl.LogPanel(title="events", config=fl.LogConfig(topic_to_render="/events")),
            ),
            fl.SplitItem(
                content=fl.ServiceCallPanel(
                    title="carry",
                    config=fl.ServiceCallConfig(
                        service_name="carry", request_payload=carry_example, button_text="carry"
                    ),
                )
            ),
            fl.SplitItem(
                content=fl.ServiceCallPanel(
                    title="cancel",
                    config=fl.ServiceCallConfig(
                        service_name="cancel",
                        request_payload=json.dumps({"task_id": "t1"}),
                        button_text="cancel",
                    ),
                )
            ),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=scene),
                fl.SplitItem(proportion=2, content=plots),
                fl.SplitItem(proportion=2, content=operator),
            ],
        )
    )


def layout_json(robots: Sequence[str]) -> str:
    """The layout as the file Foxglove imports (indented, stable)."""
    return json.dumps(json.loads(build_layout(robots).to_json()), indent=2) + "\n"
