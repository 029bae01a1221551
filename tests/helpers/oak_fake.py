"""A fake ``depthai`` module (3.x API subset) for the OAK driver tests.

It implements exactly the depthai calls :mod:`drivers.depthai_adapter` makes - device discovery,
``Device(DeviceInfo(id))``, ``Pipeline(device)`` with Camera / StereoDepth nodes, non-blocking
output queues that overwrite their oldest message when full, ImgFrame with sequence numbers,
timestamps and an ImgTransformation - and lets a test drive the "hardware": emit frames, skip
sequence numbers, unplug and replug. ``FAKE_API`` lists every attribute path used, and
tests/test_oak_adapter.py checks each one exists in the installed depthai, so the fake cannot
drift from the real API unnoticed.
"""
from __future__ import annotations

import collections
import enum
import threading
import time
import types
from datetime import timedelta

import numpy as np

from drivers import oak as _oak
from drivers.camera import Intrinsics
from drivers.synthetic_depth import Plane, Sphere, default_intrinsics, render_depth_mm

# (object path in depthai, keyword arguments our code passes by name)
FAKE_API = [
    ("__version__", ()),
    ("Device.getAllAvailableDevices", ()), ("Device.__init__", ("deviceInfo",)),
    ("Pipeline.__init__", ("defaultDevice",)),
    ("Device.getDeviceId", ()), ("Device.getProductName", ()), ("Device.getDeviceName", ()),
    ("Device.getUsbSpeed", ()), ("Device.getPlatformAsString", ()),
    ("Device.getConnectedCameras", ()), ("Device.readCalibration", ()), ("Device.close", ()),
    ("DeviceInfo.getDeviceId", ()), ("DeviceInfo.name", ()), ("DeviceInfo.state", ()),
    ("DeviceInfo.protocol", ()), ("DeviceInfo.platform", ()),
    ("CameraBoardSocket.CAM_A", ()), ("CameraBoardSocket.CAM_B", ()),
    ("CameraBoardSocket.CAM_C", ()),
    ("Pipeline.create", ()), ("Pipeline.start", ()), ("Pipeline.stop", ()),
    ("Pipeline.isRunning", ()), ("Pipeline.setStopOnDeviceLoss", ()),
    ("Device.setMaxReconnectionAttempts", ()),
    ("node.Camera.build", ("sensorFps",)), ("node.Camera.requestOutput", ("fps", "type")),
    ("node.StereoDepth.build", ("presetMode",)),
    ("node.StereoDepth.setLeftRightCheck", ()), ("node.StereoDepth.setSubpixel", ()),
    ("node.StereoDepth.setExtendedDisparity", ()), ("node.StereoDepth.setDepthAlign", ()),
    ("node.StereoDepth.setOutputSize", ()), ("node.StereoDepth.initialConfig", ()),
    ("node.StereoDepth.depth", ()),
    ("node.StereoDepth.PresetMode.DEFAULT", ()), ("node.StereoDepth.PresetMode.FAST_DENSITY", ()),
    ("node.StereoDepth.PresetMode.HIGH_DETAIL", ()),
    ("Node.Output.createOutputQueue", ("maxSize", "blocking")),
    ("StereoDepthConfig.setConfidenceThreshold", ()), ("StereoDepthConfig.setMedianFilter", ()),
    ("StereoDepthConfig.postProcessing", ()),
    ("StereoDepthConfig.AlgorithmControl.DepthAlign.RECTIFIED_RIGHT", ()),
    ("StereoDepthConfig.PostProcessing.SpeckleFilter.enable", ()),
    ("StereoDepthConfig.PostProcessing.SpatialFilter.enable", ()),
    ("StereoDepthConfig.PostProcessing.TemporalFilter.enable", ()),
    ("StereoDepthConfig.PostProcessing.ThresholdFilter.minRange", ()),
    ("StereoDepthConfig.PostProcessing.ThresholdFilter.maxRange", ()),
    ("MedianFilter.KERNEL_3x3", ()), ("MedianFilter.MEDIAN_OFF", ()),
    ("ImgFrame.Type.BGR888i", ()),
    ("ImgFrame.getFrame", ()), ("ImgFrame.getCvFrame", ()), ("ImgFrame.getSequenceNum", ()),
    ("ImgFrame.getTimestamp", ()), ("ImgFrame.getTimestampDevice", ()),
    ("ImgFrame.getTransformation", ()),
    ("ImgTransformation.isValid", ()), ("ImgTransformation.getIntrinsicMatrix", ()),
    ("ImgTransformation.getSize", ()),
    ("MessageQueue.get", ()), ("MessageQueue.tryGet", ()), ("MessageQueue.QueueException", ()),
    ("CalibrationHandler.getCameraIntrinsics", ()),
    ("CalibrationHandler.getDistortionCoefficients", ()),
    ("CalibrationHandler.getCameraExtrinsics", ()),
    ("CalibrationHandler.getBaselineDistance", ()),
    ("Clock.now", ()),
    # issue 14: the configurable OAK
    ("CameraExposureOffset.MIDDLE", ()),
    ("Device.setIrLaserDotProjectorIntensity", ()), ("Device.setIrFloodLightIntensity", ()),
    ("Device.getIrDrivers", ()),
    ("node.StereoDepth.inputAlignTo", ()), ("Node.Output.link", ()),
    ("ImgTransformation.getDistortionCoefficients", ()),
    ("MedianFilter.KERNEL_5x5", ()), ("MedianFilter.KERNEL_7x7", ()),
    ("StereoDepthConfig.PostProcessing.SpeckleFilter.speckleRange", ()),
    ("StereoDepthConfig.PostProcessing.SpatialFilter.alpha", ()),
    ("StereoDepthConfig.PostProcessing.SpatialFilter.delta", ()),
    ("StereoDepthConfig.PostProcessing.SpatialFilter.holeFillingRadius", ()),
    ("StereoDepthConfig.PostProcessing.SpatialFilter.numIterations", ()),
    ("StereoDepthConfig.PostProcessing.TemporalFilter.alpha", ()),
    ("StereoDepthConfig.PostProcessing.TemporalFilter.persistencyMode", ()),
    ("StereoDepthConfig.PostProcessing.DecimationFilter.decimationFactor", ()),
    ("StereoDepthConfig.postProcessing", ()),
]
# every name OakConfig offers for an enum must exist in depthai too
FAKE_API += [(f"node.StereoDepth.PresetMode.{n}", ()) for n in _oak.PRESETS]
FAKE_API += [(f"StereoDepthConfig.PostProcessing.TemporalFilter.PersistencyMode.{n}", ())
             for n in _oak.PERSISTENCY]

NATIVE = (1280, 800)
K_NATIVE = default_intrinsics(*NATIVE)
# The colour camera (CAM_A) has its own optics: other focal length and centre, and distortion.
K_COLOR_NATIVE = Intrinsics(1280, 800, 1010.0, 1008.0, 652.0, 395.0)
DIST_COLOR = [0.012, -0.021, 0.0004, -0.0003, 0.002] + [0.0] * 9
EXPOSURE_NS = 4_000_000      # the fake's exposure time; getTimestamp() is its end
SCENE = [Plane((0.0, 0.0, 1.0), 0.9), Sphere((0.0, 0.0, 0.5), 0.05)]


class XLinkDeviceState(enum.Enum):
    X_LINK_ANY_STATE = 0
    X_LINK_BOOTED = 1
    X_LINK_UNBOOTED = 2


class XLinkProtocol(enum.Enum):
    X_LINK_USB_VSC = 0
    X_LINK_TCP_IP = 4


class XLinkPlatform(enum.Enum):
    X_LINK_MYRIAD_X = 2


class CameraBoardSocket(enum.Enum):
    CAM_A = 0
    CAM_B = 1
    CAM_C = 2


class MedianFilter(enum.Enum):
    MEDIAN_OFF = 0
    KERNEL_3x3 = 3
    KERNEL_5x5 = 5
    KERNEL_7x7 = 7


class PresetMode(enum.Enum):
    FAST_ACCURACY = 0
    FAST_DENSITY = 1
    DEFAULT = 2
    FACE = 3
    HIGH_DETAIL = 4
    ROBOTICS = 5
    DENSITY = 6
    ACCURACY = 7


class DepthAlign(enum.Enum):
    AUTO = 0
    RECTIFIED_RIGHT = 1
    RECTIFIED_LEFT = 2


class UsbSpeed(enum.Enum):
    SUPER = 4


class ImgType(enum.Enum):
    RAW16 = 0
    BGR888i = 1


class QueueException(RuntimeError):
    pass


class CameraExposureOffset(enum.Enum):
    START = 0
    MIDDLE = 1
    END = 2


class PersistencyMode(enum.Enum):
    PERSISTENCY_OFF = 0
    VALID_8_OUT_OF_8 = 1
    VALID_2_IN_LAST_3 = 2
    VALID_2_IN_LAST_4 = 3
    VALID_2_OUT_OF_8 = 4
    VALID_1_IN_LAST_2 = 5
    VALID_1_IN_LAST_5 = 6
    VALID_1_IN_LAST_8 = 7
    PERSISTENCY_INDEFINITELY = 8


class FakeHardware:
    """One physical OAK as the test sees it."""

    def __init__(self, device_id: str = "1844301011B546F500", name: str = "1.2.3",
                 product: str = "OAK-D-PRO", frame_intrinsics: bool = True,
                 color_image=None) -> None:
        self.id, self.name, self.product = device_id, name, product
        # color_image(width, height, seq) -> (h, w, 3) uint8: what the colour camera sees
        self.color_image = color_image
        self.ir: dict = {}                         # emitter -> intensity set by the host
        self.last_stamps: tuple | None = None      # (host, device) end-of-exposure timedeltas
        self.connected = True
        self.frame_intrinsics = frame_intrinsics   # False: frames carry no valid transformation
        self.pipeline: "Pipeline | None" = None
        self.seq = 0
        self.opens = 0
        self.lock = threading.Lock()

    @property
    def streaming(self) -> bool:
        p = self.pipeline
        return p is not None and p.running

    def wait_streaming(self, timeout: float = 5.0) -> None:
        end = time.monotonic() + timeout
        while not self.streaming:
            if time.monotonic() > end:
                raise TimeoutError("fake OAK never started streaming")
            time.sleep(0.005)

    def emit(self, n: int = 1, skip: int = 0) -> list[int]:
        """Produce n depth frames (first after ``skip`` lost sequence numbers) atomically into
        the running pipeline's queues; returns their sequence numbers."""
        with self.lock:
            p = self.pipeline
            if p is None or not p.running:
                raise RuntimeError("fake OAK is not streaming")
            self.seq += skip
            seqs = []
            frames = []
            for _ in range(n):
                frames.append(p.make_frame(self.seq))
                seqs.append(self.seq)
                self.seq += 1
            for q, kind in p.queues:
                q.put_many([f[kind] for f in frames if f.get(kind) is not None])
            return seqs

    def unplug(self) -> None:
        self.connected = False
        p = self.pipeline
        if p is not None:
            p.crash()

    def plug(self) -> None:
        self.connected = True


class World:
    def __init__(self, *hw: FakeHardware) -> None:
        self.hardware = {h.id: h for h in hw}


def make_fake_dai(world: World) -> types.ModuleType:
    """A module object standing in for ``depthai``."""
    dai = types.ModuleType("depthai_fake")
    dai.__version__ = "3.12.0"
    dai.XLinkDeviceState, dai.XLinkProtocol, dai.XLinkPlatform = (
        XLinkDeviceState, XLinkProtocol, XLinkPlatform)
    dai.CameraBoardSocket = CameraBoardSocket
    dai.MedianFilter = MedianFilter
    dai.UsbSpeed = UsbSpeed
    dai.CameraExposureOffset = CameraExposureOffset

    class DeviceInfo:
        def __init__(self, device_id: str = "", hw: FakeHardware | None = None) -> None:
            self._id = device_id
            self.name = hw.name if hw else ""
            self.state = (XLinkDeviceState.X_LINK_UNBOOTED if hw
                          else XLinkDeviceState.X_LINK_ANY_STATE)
            self.protocol = XLinkProtocol.X_LINK_USB_VSC
            self.platform = XLinkPlatform.X_LINK_MYRIAD_X

        def getDeviceId(self) -> str:
            return self._id

    class CalibrationHandler:
        def getCameraIntrinsics(self, socket, resizeWidth=-1, resizeHeight=-1):
            K = K_COLOR_NATIVE if socket == CameraBoardSocket.CAM_A else K_NATIVE
            if resizeWidth > 0:
                K = K.scaled(resizeWidth, resizeHeight)
            return K.matrix.tolist()

        def getDistortionCoefficients(self, socket):
            return list(DIST_COLOR) if socket == CameraBoardSocket.CAM_A else [0.0] * 14

        def getCameraExtrinsics(self, src, dst):
            T = np.eye(4)
            b_to_c = (src, dst) == (CameraBoardSocket.CAM_B, CameraBoardSocket.CAM_C)
            T[0, 3] = -7.5 if b_to_c else 3.75
            return T.tolist()

        def getBaselineDistance(self):
            return 7.5

    class Device:
        def __init__(self, info: DeviceInfo | None = None) -> None:
            hws = [h for h in world.hardware.values() if h.connected]
            if info is not None:
                hws = [h for h in hws if info.getDeviceId() in (h.id, h.name)]
            if not hws:
                raise RuntimeError("No available devices")
            if hws[0].pipeline is not None and hws[0].pipeline.running:
                raise RuntimeError("X_LINK_DEVICE_ALREADY_IN_USE")
            self.hw = hws[0]
            self.hw.opens += 1
            self.closed = False

        @staticmethod
        def getAllAvailableDevices():
            return [DeviceInfo(h.id, h) for h in world.hardware.values() if h.connected]

        def getDeviceId(self):
            return self.hw.id

        def getProductName(self):
            return self.hw.product

        def getDeviceName(self):
            return self.hw.product

        def getUsbSpeed(self):
            return UsbSpeed.SUPER

        def getPlatformAsString(self):
            return "RVC2"

        def getConnectedCameras(self):
            return [CameraBoardSocket.CAM_A, CameraBoardSocket.CAM_B, CameraBoardSocket.CAM_C]

        def readCalibration(self):
            return CalibrationHandler()

        def setMaxReconnectionAttempts(self, n, callback=None):
            self.max_reconnects = n

        def getIrDrivers(self):
            return [("LM3644", 2, 0x63)] if "PRO" in self.hw.product.upper() else []

        def setIrLaserDotProjectorIntensity(self, intensity, mask=-1):
            if not self.getIrDrivers():
                return False
            self.hw.ir["dot"] = float(intensity)
            return True

        def setIrFloodLightIntensity(self, intensity, mask=-1):
            if not self.getIrDrivers():
                return False
            self.hw.ir["flood"] = float(intensity)
            return True

        def close(self):
            self.closed = True

    class ImgTransformation:
        def __init__(self, K, size, valid=True, dist=None):
            self._K, self._size, self._valid = K, size, valid
            self._dist = list(dist) if dist is not None else [0.0] * 14

        def getDistortionCoefficients(self):
            return list(self._dist)

        def isValid(self):
            return self._valid

        def getIntrinsicMatrix(self):
            return self._K.tolist()

        def getSize(self):
            return self._size

    class ImgFrame:
        Type = ImgType

        def __init__(self, data, seq, ts, ts_dev, transformation):
            self._data, self._seq, self._ts, self._tsd = data, seq, ts, ts_dev
            self._tr = transformation

        def getFrame(self):
            return self._data

        def getCvFrame(self):
            return self._data

        def getSequenceNum(self):
            return self._seq

        @staticmethod
        def _at(ts, offset):
            # depthai: the plain stamp is the end of the exposure; START / MIDDLE go back
            if offset is None or offset == CameraExposureOffset.END:
                return ts
            back = EXPOSURE_NS if offset == CameraExposureOffset.START else EXPOSURE_NS // 2
            return ts - timedelta(microseconds=back // 1000)

        def getTimestamp(self, offset=None):
            return self._at(self._ts, offset)

        def getTimestampDevice(self, offset=None):
            return self._at(self._tsd, offset)

        def getTransformation(self):
            return self._tr

        def getWidth(self):
            return self._data.shape[1]

        def getHeight(self):
            return self._data.shape[0]

    class MessageQueue:
        """Non-blocking output queue: a full queue drops its oldest message (depthai's
        behaviour with blocking=False)."""

        def __init__(self, maxSize: int, blocking: bool) -> None:
            self.max, self.blocking = int(maxSize), bool(blocking)
            self.q: collections.deque = collections.deque()
            self.cond = threading.Condition()
            self.closed = False
            self.overwritten = 0

        def put_many(self, msgs) -> None:
            with self.cond:
                for m in msgs:
                    if len(self.q) >= self.max:
                        self.q.popleft()
                        self.overwritten += 1
                    self.q.append(m)
                self.cond.notify_all()

        def close(self) -> None:
            with self.cond:
                self.closed = True
                self.cond.notify_all()

        def get(self, timeout: timedelta | None = None):
            end = None if timeout is None else time.monotonic() + timeout.total_seconds()
            with self.cond:
                while not self.q:
                    if self.closed:
                        raise QueueException("Communication exception - possible device error/"
                                             "misconfiguration. Original message 'Couldn't read "
                                             "data from stream: 'depth' (X_LINK_ERROR)'")
                    rem = None if end is None else end - time.monotonic()
                    if rem is not None and rem <= 0:
                        return None
                    self.cond.wait(rem)
                return self.q.popleft()

        def tryGet(self):
            with self.cond:
                if self.closed:
                    raise QueueException("queue closed")
                return self.q.popleft() if self.q else None

    MessageQueue.QueueException = QueueException

    class Input:
        def __init__(self, node, name):
            self.node, self.name = node, name
            self.linked = None

    class Output:
        def __init__(self, pipeline, kind, size=None):
            self.pipeline, self.kind, self.size = pipeline, kind, size

        def link(self, to) -> None:
            assert isinstance(to, Input), "link() takes a node input"
            to.linked = self
            self.pipeline.log.append(("link", self.kind, to.name))

        def createOutputQueue(self, maxSize: int = 16, blocking: bool = False):
            q = MessageQueue(maxSize, blocking)
            self.pipeline.queues.append((q, self.kind))
            return q

    class Camera:
        def __init__(self, pipeline):
            self.pipeline = pipeline
            self.socket = None

        def build(self, boardSocket=None, sensorResolution=None, sensorFps=None):
            self.socket, self.sensor_fps = boardSocket, sensorFps
            self.pipeline.log.append(("Camera.build", boardSocket, sensorFps))
            return self

        def requestOutput(self, size, type=None, resizeMode=None, fps=None, **kw):
            self.pipeline.log.append(("Camera.requestOutput", self.socket, tuple(size), type, fps))
            kind = "color" if self.socket == CameraBoardSocket.CAM_A else "mono"
            if kind == "color":
                self.pipeline.color_size = tuple(size)
            return Output(self.pipeline, kind, tuple(size))

    class _Filt:
        def __init__(self, **kw):
            self.__dict__.update(kw)

    class StereoDepthConfig:
        class AlgorithmControl:
            DepthAlign = DepthAlign

        class PostProcessing:
            class TemporalFilter:
                PersistencyMode = PersistencyMode

        def __init__(self):
            self.confidence = 55
            self.median = MedianFilter.MEDIAN_OFF
            self.postProcessing = types.SimpleNamespace(
                speckleFilter=_Filt(enable=False, speckleRange=50),
                spatialFilter=_Filt(enable=False, alpha=0.5, delta=3, holeFillingRadius=2,
                                    numIterations=1),
                temporalFilter=_Filt(enable=False, alpha=0.4,
                                     persistencyMode=PersistencyMode.VALID_2_IN_LAST_4),
                thresholdFilter=_Filt(minRange=0, maxRange=65535),
                decimationFilter=_Filt(decimationFactor=1))

        def setConfidenceThreshold(self, v):
            self.confidence = v
            return self

        def setMedianFilter(self, m):
            self.median = m
            return self

    class StereoDepth:
        PresetMode = PresetMode

        def __init__(self, pipeline):
            self.pipeline = pipeline
            pipeline.stereo = self
            self.initialConfig = StereoDepthConfig()
            self.depth = Output(pipeline, "depth")
            self.inputAlignTo = Input(self, "inputAlignTo")
            self.settings: dict = {}

        def build(self, left, right, presetMode=PresetMode.DEFAULT):
            assert left.kind == right.kind == "mono"
            self.settings.update(preset=presetMode, size=left.size)
            return self

        def setLeftRightCheck(self, v):
            self.settings["lr_check"] = v

        def setSubpixel(self, v):
            self.settings["subpixel"] = v

        def setExtendedDisparity(self, v):
            self.settings["extended"] = v

        def setDepthAlign(self, v):
            self.settings["align"] = v

        def setOutputSize(self, w, h):
            self.settings["output_size"] = (w, h)

    dai.node = types.SimpleNamespace(Camera=Camera, StereoDepth=StereoDepth)
    dai.StereoDepthConfig = StereoDepthConfig
    dai.ImgFrame = ImgFrame
    dai.MessageQueue = MessageQueue
    dai.DeviceInfo = DeviceInfo
    dai.Device = Device

    class Clock:
        @staticmethod
        def now():
            return timedelta(microseconds=time.monotonic_ns() // 1000)

    dai.Clock = Clock

    class Pipeline:
        def __init__(self, device: Device) -> None:
            self.device = device
            self.queues: list = []
            self.log: list = []
            self.running = False
            self.stereo = None
            self.color_size = None

        def create(self, cls):
            return cls(self)

        def start(self):
            hw = self.device.hw
            if not hw.connected:
                raise RuntimeError("device gone")
            self.running = True
            hw.seq = 0
            hw.pipeline = self

        def stop(self):
            self.running = False
            for q, _ in self.queues:
                q.close()

        def isRunning(self):
            return self.running

        def setStopOnDeviceLoss(self, stop):
            self.stop_on_loss = stop

        def crash(self):
            self.running = False
            for q, _ in self.queues:
                q.close()

        def make_frame(self, seq: int) -> dict:
            st = self.stereo.settings
            w, h = st.get("output_size") or st["size"]
            aligned = self.stereo.inputAlignTo.linked is not None
            K = (K_COLOR_NATIVE if aligned else K_NATIVE).scaled(w, h)
            thr = self.stereo.initialConfig.postProcessing.thresholdFilter
            d = render_depth_mm(K, SCENE)
            d[(d < thr.minRange) | (d > thr.maxRange)] = 0
            now = time.monotonic_ns()
            ts = timedelta(microseconds=(now - 2_000_000) // 1000)       # exposure 2 ms ago
            tsd = timedelta(microseconds=(now - 2_000_000 - 10**9) // 1000)
            hw = self.device.hw
            hw.last_stamps = (ts, tsd)
            tr = ImgTransformation(K.matrix, (w, h), valid=hw.frame_intrinsics)
            out = {"depth": ImgFrame(d, seq, ts, tsd, tr)}
            if self.color_size is not None:
                cw, ch = self.color_size
                img = (hw.color_image(cw, ch, seq) if hw.color_image is not None
                       else np.full((ch, cw, 3), seq % 256, dtype=np.uint8))
                ctr = ImgTransformation(K_COLOR_NATIVE.scaled(cw, ch).matrix, (cw, ch),
                                        valid=hw.frame_intrinsics, dist=DIST_COLOR)
                out["color"] = ImgFrame(img, seq, ts, tsd, ctr)
            return out

    dai.Pipeline = Pipeline
    dai.Node = types.SimpleNamespace(Output=Output, Input=Input)
    dai.CalibrationHandler = CalibrationHandler
    dai.ImgTransformation = ImgTransformation
    return dai


def unplug_cycle(hw: "FakeHardware", stop: threading.Event, unplug_s: float = 1.0,
                 replug_s: float = 1.6, emitted: list | None = None) -> threading.Thread:
    """A thread (not started) that emits 30 fps from ``hw`` while it is plugged in, unplugs it
    ``unplug_s`` seconds after the thread starts and plugs it back at ``replug_s``, until ``stop``
    is set. What ``hw.emit`` returns is appended to ``emitted`` when given."""
    def hardware() -> None:
        t0 = time.monotonic()
        unplugged = replugged = False
        while not stop.is_set():
            t = time.monotonic() - t0
            if not unplugged and t > unplug_s:
                hw.unplug()
                unplugged = True
            if unplugged and not replugged and t > replug_s:
                hw.plug()
                replugged = True
            if hw.streaming:
                try:
                    out = hw.emit(1)
                    if emitted is not None:
                        emitted.extend(out)
                except RuntimeError:
                    pass
            time.sleep(1 / 30)

    return threading.Thread(target=hardware, daemon=True)
