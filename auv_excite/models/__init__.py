"""Vehicle models: pure functions of (state, input, parameters).

``build_model("sway" | "6dof", vehicle)`` returns a :class:`Model`; see
:mod:`auv_excite.models.base` for what a model offers.
"""

from __future__ import annotations

from auv_excite.core.errors import ModelError
from auv_excite.models.base import Model
from auv_excite.models.sixdof import SixDofModel
from auv_excite.models.sway import SwayModel
from auv_excite.models.vehicle import Vehicle, load_vehicle

__all__ = ["MODEL_KINDS", "Model", "SixDofModel", "SwayModel", "build_model"]

MODEL_KINDS = {"sway": SwayModel, "6dof": SixDofModel}
_DEFAULT_CHANNELS = {
    "sway": ("delta_r",),
    "6dof": ("delta_rT", "delta_rB", "delta_sR", "delta_sL"),
}


def build_model(
    kind: str,
    vehicle: str | Vehicle = "hydrolab300",
    *,
    channels=None,
    identified=None,
    position: bool = False,
) -> Model:
    """Build a model of ``kind`` for ``vehicle``.

    Parameters
    ----------
    kind : {"sway", "6dof"}
        The 1-DOF sway model (MODEL.md §6) or the 6-DOF model (§7).
    vehicle : str, Path or Vehicle
        A shipped vehicle name, a TOML file, or a loaded :class:`Vehicle`.
    channels : sequence of str, optional
        Input channels; default ``["delta_r"]`` (sway) or the four fins (6-DOF; add
        ``"X_prop"`` to design the thrust too).
    position : bool
        6-DOF only: also integrate the NED position (for the 3-D pose); it is no output
        and feeds back into nothing, so identification leaves it out.
    identified : sequence of str, optional
        Parameters to identify; default the vehicle file's ``[models.<kind>]`` list.

    Examples
    --------
    >>> m = build_model("sway")
    >>> m.parameter_names, m.input_names, m.output_names
    (('Yvdot', 'Yv', 'Yvv'), ('delta_r',), ('v', 'vdot'))
    """
    if kind not in MODEL_KINDS:
        raise ModelError(f"model kind {kind!r} is not known; choose one of {list(MODEL_KINDS)}")
    v = load_vehicle(vehicle)
    if identified is None:
        identified = v.identified.get(kind)
        if not identified:
            raise ModelError(
                f"vehicle {v.name!r} has no [models.{kind}] identified list; pass identified=[...]"
            )
    args = (v, tuple(channels or _DEFAULT_CHANNELS[kind]), tuple(identified))
    if kind == "6dof":
        return SixDofModel(*args, position=position)
    if position:
        raise ModelError("position=True is only offered by the 6dof model")
    return MODEL_KINDS[kind](*args)
