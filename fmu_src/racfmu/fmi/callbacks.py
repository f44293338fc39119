"""What a host hands an FMI 2.0 FMU at instantiation: the callbacks, with our own logger.

Both masters (:mod:`racfmu.cosim`) and the battery (:mod:`racfmu.fmi.battery`) instantiate
FMUs with these, so that every message an FMU logs reaches the caller with its text.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any


def logging_callbacks(on_log: Callable[[Any, bytes, int, bytes, bytes], None]) -> Any:
    """fmi2CallbackFunctions with ``on_log`` as logger (fmpy's allocators).

    Parameters
    ----------
    on_log : callable
        ``on_log(env, instance_name, status, category, message)``, the FMI 2.0 logger's
        arguments (the message already formatted by the FMU).

    Returns
    -------
    fmpy.fmi2.fmi2CallbackFunctions
        The structure to pass to ``instantiate``. It keeps the ctypes callback alive; hold on
        to it as long as the FMU instance lives.
    """
    from fmpy.fmi2 import defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    # (no fmpy logger proxy: it has one slot per process; our FMUs pass the text itself)
    cb = fmi2CallbackFunctions()
    cb.logger = fmi2CallbackLoggerTYPE(on_log)
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    return cb
