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
        candidates: int = ...,
    ) -> None: ...
    @property
    def relpose(self) -> str: ...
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
