"""Foxglove's 3-D view of a run, derived from the ground truth and the coordinator's belief.

Truth (``truth/state``) becomes ``foxglove.FrameTransforms`` (a frame per
plate, ``truth/m<id><A|B>``, under ``world``) and a ``foxglove.SceneUpdate``
(every plate a box, coloured by its connection: latched, pinned, free). The
debug channel's belief (the docking faces where the coordinator's kinematic
model puts them) becomes the same pair under ``belief/...``, coloured by the
latch state the coordinator last heard. Phase reports, mission states and
elections become ``foxglove.Log`` lines for the phase log. The schemas are
Foxglove's own, from the ``foxglove-schemas-protobuf`` package.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.message import Message
from google.protobuf.timestamp_pb2 import Timestamp

from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

from bus.catalogue import COORDINATOR_DEBUG, ELECTION, MISSION, PHASE, ROOT, TRUTH, Topic
from bus.log.writer import SchemaRef
from bus.reasons import describe
from bus.proto import polybot_pb2 as pb

WORLD = "world"
PLATE_THICKNESS_M = 0.004
VIZ = "viz"                      # the plane of derived messages: polybot/<robot>/viz/...
TRUTH_TF, TRUTH_SCENE = "truth/tf", "truth/scene"
BELIEF_TF, BELIEF_SCENE = "belief/tf", "belief/scene"
PHASE_LOG = "log"

FREE = Color(r=0.62, g=0.64, b=0.70, a=1.0)
PINNED = Color(r=1.0, g=0.60, b=0.10, a=1.0)      # pins in the holes, no latch yet
HELD = Color(r=0.20, g=0.78, b=0.25, a=1.0)       # a latch holds the plates
BELIEF = {pb.LATCH_LATCHED: Color(r=0.20, g=0.78, b=0.25, a=0.45),
          pb.LATCH_OPENING: Color(r=1.0, g=0.85, b=0.10, a=0.45),
          pb.LATCH_OPEN: Color(r=1.0, g=0.85, b=0.10, a=0.45),
          pb.LATCH_CLOSING: Color(r=1.0, g=0.60, b=0.10, a=0.45)}
BELIEF_DEFAULT = Color(r=0.25, g=0.45, b=1.0, a=0.45)


def descriptor_set(descriptor: Descriptor) -> bytes:
    """A FileDescriptorSet of ``descriptor``'s file and everything it imports."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(f: FileDescriptor) -> None:
        if f.name in seen:
            return
        seen.add(f.name)
        for dep in f.dependencies:
            add(dep)
        f.CopyToProto(fds.file.add())

    add(descriptor.file)
    return fds.SerializeToString()


def protobuf_schema(message: type[Message]) -> SchemaRef:
    return SchemaRef(message.DESCRIPTOR.full_name, "protobuf", descriptor_set(message.DESCRIPTOR))


def viz_key(robot: str, name: str) -> str:
    return f"{ROOT}/{robot}/{VIZ}/{name}"


def plate_frame(prefix: str, module_id: int, face: int) -> str:
    return f"{prefix}/m{module_id}{'AB'[face & 1]}"


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


class SceneDeriver:
    """Turns polybot messages into Foxglove's: ``derive`` returns (key, message) pairs.

    ``plate_m`` is the plate's side (a box of ``PLATE_THICKNESS_M`` along its
    normal, x); ``offset_ns`` is added to every timestamp (the log's
    wall-clock epoch offset, 0 for sim time).
    """

    INPUTS: tuple[Topic, ...] = (TRUTH, COORDINATOR_DEBUG, PHASE, MISSION, ELECTION)
    OUTPUTS: dict[str, type[Message]] = {TRUTH_TF: FrameTransforms, TRUTH_SCENE: SceneUpdate,
                                         BELIEF_TF: FrameTransforms, BELIEF_SCENE: SceneUpdate,
                                         PHASE_LOG: Log}

    def __init__(self, robot: str, plate_m: float, offset_ns: int = 0) -> None:
        self.robot, self.plate_m, self.offset_ns = robot, plate_m, offset_ns
        self._mission_state = -1
        self._size = Vector3(x=PLATE_THICKNESS_M, y=plate_m, z=plate_m)
        self._keys = {prefix: (viz_key(robot, f"{prefix}/tf"), viz_key(robot, f"{prefix}/scene"))
                      for prefix in ("truth", "belief")}
        self._frame_cache: dict[str, tuple[tuple[tuple[int, int], ...], list[str]]] = {}

    def derive(self, topic: Topic, msg: Message) -> list[tuple[str, Message]]:
        stamp = _stamp(msg.header.stamp_ns + self.offset_ns)
        if topic is TRUTH:
            return self._truth(msg, stamp)
        if topic is COORDINATOR_DEBUG and msg.belief:
            return self._belief(msg, stamp)
        if topic is MISSION:
            if msg.state == self._mission_state:     # the 1 Hz repeats say nothing new
                return []
            self._mission_state = msg.state
        if topic in (PHASE, MISSION, ELECTION):
            return [(viz_key(self.robot, PHASE_LOG), _log_line(topic, msg, stamp))]
        return []

    def _boxes(self, prefix: str, plates: list[tuple[pb.PlatePose, Color]], stamp: Timestamp
               ) -> list[tuple[str, Message]]:
        tf, scene = FrameTransforms(), SceneUpdate()
        size, keys = self._size, self._keys[prefix]
        for frame, (plate, colour) in zip(self._frames(prefix, plates), plates):
            px, py, pz = plate.px, plate.py, plate.pz
            qw, qx, qy, qz = plate.qw, plate.qx, plate.qy, plate.qz
            t = tf.transforms.add(parent_frame_id=WORLD, child_frame_id=frame)
            t.timestamp.CopyFrom(stamp)
            t.translation.x, t.translation.y, t.translation.z = px, py, pz
            r = t.rotation
            r.w, r.x, r.y, r.z = qw, qx, qy, qz
            e = scene.entities.add(frame_id=WORLD, id=frame, frame_locked=False)
            e.timestamp.CopyFrom(stamp)
            cube = e.cubes.add()
            p, q = cube.pose.position, cube.pose.orientation
            p.x, p.y, p.z = px, py, pz
            q.w, q.x, q.y, q.z = qw, qx, qy, qz
            cube.color.CopyFrom(colour)
            cube.size.CopyFrom(size)
        return [(keys[0], tf), (keys[1], scene)]

    def _frames(self, prefix: str, plates: list[tuple[pb.PlatePose, Color]]) -> list[str]:
        """Each plate's frame id; module 0's several fixed frames get primes to tell them apart."""
        faces = tuple((p.module_id, p.face) for p, _ in plates)
        cached = self._frame_cache.get(prefix)
        if cached is not None and cached[0] == faces:
            return cached[1]
        frames, seen = [], set()
        for module_id, face in faces:
            frame = plate_frame(prefix, module_id, face)
            while frame in seen:
                frame += "'"
            seen.add(frame)
            frames.append(frame)
        self._frame_cache[prefix] = (faces, frames)
        return frames

    def _truth(self, truth: pb.Truth, stamp: Timestamp) -> list[tuple[str, Message]]:
        state: dict[tuple[int, int], Color] = {}
        for c in truth.connections:
            colour = HELD if c.held else PINNED
            for face in ((c.module_a, c.face_a), (c.module_b, c.face_b)):
                if state.get(face) is not HELD:
                    state[face] = colour
        plates = [(p, state.get((p.module_id, p.face), FREE) if p.module_id else FREE)
                  for p in truth.plates]
        return self._boxes("truth", plates, stamp)

    def _belief(self, debug: pb.CoordinatorDebug, stamp: Timestamp) -> list[tuple[str, Message]]:
        latch = {(b.module_id, b.face): b.state for b in debug.latches}
        plates = [(p, BELIEF.get(latch.get((p.module_id, p.face), 0), BELIEF_DEFAULT))
                  for p in debug.belief]
        return self._boxes("belief", plates, stamp)


def _name(enum: object, value: int) -> str:
    try:
        return enum.Name(value).lower()  # type: ignore[attr-defined]
    except ValueError:
        return str(value)


def _log_line(topic: Topic, msg: Message, stamp: Timestamp) -> Log:
    level = Log.INFO
    if topic is PHASE:
        event = "started" if msg.event == pb.PHASE_STARTED else "ended"
        text = f"{_name(pb.DockPhase, msg.phase)} {event} ({_name(pb.DockMethod, msg.method)})"
        if msg.event == pb.PHASE_ENDED and not msg.ok:
            text += f": failed, {describe(msg.reason, msg.value, msg.limit)}"
            level = Log.ERROR
    elif topic is MISSION:
        text = f"mission {_name(pb.MissionState, msg.state)}"
        if msg.state == pb.MISSION_FAILED:
            text += f": {describe(msg.reason, msg.value, msg.limit)}"
            level = Log.ERROR
    else:
        text = f"module {msg.leader} coordinates term {msg.epoch} ({msg.live_count} alive)"
    return Log(timestamp=stamp, level=level, message=text, name=f"module {msg.header.src}")
