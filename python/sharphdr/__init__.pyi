"""Types of the sharphdr package (see __init__.py for the documentation)."""

import os
from dataclasses import dataclass
from typing import Any, Callable, Dict, List, Literal, Optional, Sequence, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str

PathLike = Union[str, os.PathLike[str]]
Preset = Literal["fast", "balanced", "best"]

class Error(Exception): ...
class InputError(Error): ...
class ParameterError(Error): ...

class Motion(TypedDict):
    dx: float
    dy: float
    theta_deg: float

@dataclass
class Result:
    radiance: npt.NDArray[np.float32]
    response: npt.NDArray[np.float32]
    kernels: List[npt.NDArray[np.float32]]
    alignment: List[Motion]
    report: Dict[str, Any]

@dataclass
class Frame:
    path: str
    index: int
    pixels: Union[npt.NDArray[np.uint8], npt.NDArray[np.uint16]]
    time: float
    exposure: float
    time_source: str
    bit_depth: int
    exif: Optional[Dict[str, Any]] = ...

@dataclass
class Simulation:
    frames: List[npt.NDArray[np.uint8]]
    times: List[float]
    truth: npt.NDArray[np.float32]
    info: Dict[str, Any] = ...

def preset_params(preset: Preset = ...) -> Dict[str, Dict[str, Any]]: ...
def merge(
    frames: Sequence[Union[PathLike, npt.NDArray[np.uint8], npt.NDArray[np.uint16]]],
    times: Optional[Sequence[float]] = ...,
    *,
    preset: Preset = ...,
    params: Optional[Dict[str, Dict[str, Any]]] = ...,
    deblur: bool = ...,
    seed: int = ...,
    threads: Optional[int] = ...,
    progress: Optional[Callable[[Dict[str, Any]], None]] = ...,
) -> Result: ...
def read_bracket(
    paths: Sequence[PathLike], times: Optional[Sequence[float]] = ...
) -> List[Frame]: ...
def write_exr(
    path: PathLike,
    radiance: npt.NDArray[np.float32],
    *,
    float32: bool = ...,
    compression: Literal["none", "rle", "zip", "piz"] = ...,
) -> None: ...
def read_radiance(path: PathLike) -> npt.NDArray[np.float32]: ...
def score(
    result: Union[Result, npt.NDArray[np.float32], PathLike],
    truth: Union[npt.NDArray[np.float32], PathLike],
    *,
    margin: Optional[int] = ...,
    truth_json: Optional[PathLike] = ...,
) -> Dict[str, Any]: ...
def simulate(
    truth: Union[npt.NDArray[np.float32], PathLike],
    *,
    frames: int = ...,
    stops: float = ...,
    curve: str = ...,
    shake: Optional[Sequence[float]] = ...,
    motion: Sequence[float] = ...,
    noise: bool = ...,
    seed: int = ...,
    max_side: Optional[int] = ...,
    threads: Optional[int] = ...,
) -> Simulation: ...
