"""tilecast: direct volume rendering on CPUs through OpenCL, after Wang & JaJa's hybrid
object/image-order algorithm."""
from .camera import Camera
from .errors import (CameraError, DeviceError, RenderOptionError, TilecastError, TransferFunctionError,
                     VolumeDataError, VolumeFileError)
from .io import load
from .frame import Frame
from .preprocess import build_index
from .render import Renderer
from .transfer import (TransferFunction, auto_transfer_function, default_transfer_function,
                       grey_ramp_transfer_function)
from .viewer.notebook import show       # Jupyter widget; anywidget is imported when it is called
from .volume import Volume

__version__ = "0.1.0"
__all__ = ["Camera", "Frame", "Renderer", "TransferFunction", "Volume", "load", "build_index",
           "show", "default_transfer_function", "auto_transfer_function", "grey_ramp_transfer_function",
           "TilecastError", "VolumeFileError", "VolumeDataError", "TransferFunctionError", "CameraError",
           "RenderOptionError", "DeviceError"]
