"""The Foxglove layout shipped in ``docs/foxglove_layout.json``, built with foxglove-sdk's layouts.

A 3-D panel (truth and belief plates in the ``world`` frame), the docking
faces' IR values, every joint's sensed angle, the phase log and the
coordinator's debug channel. ``python -m deploy.debug.layout`` rewrites the
file; a test checks that it is up to date.
"""

from __future__ import annotations

import sys
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json"


def layout_json(robot: str = "grow", modules: tuple[int, ...] = tuple(range(1, 8)),
                ir_modules: tuple[int, ...] = (6, 7), coordinator: int = 1) -> str:
    """The layout for ``robot`` (the demo's by default), as Foxglove's layout JSON."""
    import foxglove.layouts as fl

    root = f"polybot/{robot}"
    scene = {f"{root}/viz/{name}/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True)
             for name in ("truth", "belief")}
    three_d = fl.ThreeDeePanel(title="truth (solid) and belief (translucent)",
                               config=fl.ThreeDeeConfig(follow_tf="world", topics=scene))
    ir = fl.PlotPanel(title="IR readings (counts)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{root}/bus/ir/{m}.values[{i}]", label=f"module {m} value {i}")
        for m in ir_modules for i in (0, 5, 10, 15)]))
    joints = fl.PlotPanel(title="joint angles (rad)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{root}/bus/joint_state/{m}.angle_rad", label=f"joint {m}")
        for m in modules]))
    phases = fl.LogPanel(title="phase log", config=fl.LogConfig(topic_to_render=f"{root}/viz/log"))
    debug = fl.RawMessagesPanel(title="coordinator debug",
                                config=fl.RawMessagesConfig(
                                    topic_path=f"{root}/debug/coordinator/{coordinator}"))

    def column(*panels: object) -> object:
        return fl.SplitContainer(direction="column",
                                 items=[fl.SplitItem(content=p) for p in panels])

    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=column(three_d, phases)),
        fl.SplitItem(proportion=1, content=column(ir, joints, debug)),
    ]))
    return layout.to_json()


def main() -> int:
    DOC.write_text(layout_json() + "\n")
    print(DOC)
    return 0


if __name__ == "__main__":
    sys.exit(main())
