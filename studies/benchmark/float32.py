"""The default solver in 32-bit floats (``QUADJAX_X64=0``, in a fresh process): speed, and the
error against the 64-bit reference of :mod:`.work_precision`."""

from __future__ import annotations

from .common import Setup, child_env, run_child
from .work_precision import errors_against, reference_final_positions


def float32_mode(setup: Setup, batch: int = 64, speed_batch: int = 1024) -> dict:
    import numpy as np

    _, reference = reference_final_positions(setup, batch)
    result, _ = run_child(
        "float32_child", "--batch", batch, "--speed-batch", speed_batch,
        "--horizon", setup.horizon_s, env=child_env(QUADJAX_X64="0"),
    )  # fmt: skip
    errors = errors_against(result.pop("final_positions"), reference)
    result.update(batch=speed_batch, max_final_position_error_m=float(errors.max()),
                  median_final_position_error_m=float(np.median(errors)))  # fmt: skip
    print(
        f"  float32: {result['trajectories_per_s']:.0f} trajectories/s, error max "
        f"{errors.max():.1e} m, median {np.median(errors):.1e} m",
        flush=True,
    )
    return result
