import os
from typing import Any, Dict, List, Optional, Sequence, Union

import numpy as np

Image = Union[str, os.PathLike, bytes, bytearray, memoryview, np.ndarray]

__version__: str

def version() -> str: ...

class Localizer:
    def __init__(
        self,
        weights: Union[str, os.PathLike],
        map: Union[str, os.PathLike],
        relpose: Optional[str] = ...,
        intrinsics: Optional[str] = ...,
        adapter: Optional[str] = ...,
        candidates: Optional[int] = ...,
    ) -> None: ...
    @property
    def relpose(self) -> str: ...
    @property
    def candidates(self) -> Optional[int]: ...
    def localize(self, image: Image, name: Optional[str] = ..., index: int = ...) -> Dict[str, Any]: ...
    def localize_batch(self, images: Sequence[Image], batch: int = ...) -> List[Dict[str, Any]]: ...

def embed(
    weights: Union[str, os.PathLike],
    images: Sequence[Union[str, os.PathLike]],
    adapter: Optional[str] = ...,
    batch: int = ...,
    resize: Optional[int] = ...,
    crop: Optional[int] = ...,
) -> np.ndarray: ...

def build_map(
    weights: Union[str, os.PathLike],
    dataset: Union[str, os.PathLike],
    out: Union[str, os.PathLike],
    split: str = ...,
    intrinsics: Optional[str] = ...,
    features: bool = ...,
    max_keypoints: Optional[int] = ...,
    sift: str = ...,
    adapter: Optional[str] = ...,
) -> Dict[str, int]: ...
def add_to_map(
    weights: Union[str, os.PathLike],
    dataset: Union[str, os.PathLike],
    map: Union[str, os.PathLike],
    split: str = ...,
    intrinsics: Optional[str] = ...,
    features: bool = ...,
    max_keypoints: Optional[int] = ...,
    sift: str = ...,
    adapter: Optional[str] = ...,
) -> Dict[str, int]: ...
def fuse(record: Union[str, Dict[str, Any]], neighbours: Optional[int] = ..., translation_threshold: Optional[float] = ..., rotation_threshold: Optional[float] = ...) -> Dict[str, Any]: ...
def evaluate(
    weights: Union[str, os.PathLike],
    map: Union[str, os.PathLike],
    dataset: Union[str, os.PathLike],
    split: str = ...,
    relpose: Optional[str] = ...,
    intrinsics: Optional[str] = ...,
    candidates: Optional[int] = ...,
    top: Optional[int] = ...,
    adapter: Optional[str] = ...,
) -> Dict[str, Any]: ...
