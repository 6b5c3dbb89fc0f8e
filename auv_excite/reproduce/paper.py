"""The numbers of Nouri & Valadi (2017) that the reproduction sets beside its own.

MODEL.md §9 lists them with the tables they come from; Table 4 is as extracted from the
paper's text. :mod:`auv_excite.reproduce.report` computes the verdicts against them and
:mod:`auv_excite.reproduce.figures` prints them in the report.
"""

from __future__ import annotations

__all__ = [
    "PAPER_CONSTRAINT_KEPT",
    "PAPER_TABLE2_STD",
    "PAPER_TABLE3_RU",
    "PAPER_TABLE4_STD",
    "PAPER_TABLE5",
]

#: Table 2: Monte Carlo std of the sway estimates at nominal, per design.
PAPER_TABLE2_STD = {
    "optimal": {"Yvdot": 4.31, "Yv": 3.11, "Yvv": 151.1},
    "robust": {"Yvdot": 3.53, "Yv": 3.22, "Yvv": 157.06},
}
#: Table 3: mean and std of RU [%] (Eq. 25) under ±25 %, per design.
PAPER_TABLE3_RU = {
    "optimal": {"Yvdot": (2.341, 0.160), "Yv": (0.316, 0.002), "Yvv": (14.942, 4.961)},
    "robust": {"Yvdot": (1.845, 0.167), "Yv": (0.287, 0.003), "Yvv": (14.110, 4.433)},
}
#: Fig. 6: runs keeping |v̇| <= 0.05 m/s² under ±25 %, of ``runs``.
PAPER_CONSTRAINT_KEPT = {"optimal": 667, "robust": 1000, "runs": 1000}
#: Table 4: Monte Carlo std of the 6-DOF estimates at nominal (robust design).
PAPER_TABLE4_STD = {  # the extraction scrambles the layout; pairings follow the row order
    "Xudot": 4.5712,
    "Yvdot": 0.8768,
    "Yrdot": 2.7607,
    "Zwdot": 7.2018,
    "Zqdot": 0.6080,
    "Kpdot": 0.0003,
    "Mwdot": 1.624,
    "Mqdot": 0.0827,
    "Nvdot": 0.2197,
    "Nrdot": 0.4784,
    "Xu": 4.1851,
    "Yv": 25.8660,
    "Yr": 49.0000,
    "Zw": 39.3984,
    "Zq": 41.8916,
    "Kp": 0.0046,
    "Mw": 16.9185,
    "Mq": 6.0746,
    "Nv": 19.9342,
    "Nr": 11.1071,
    "Xuu": 0.1066,
    "Yvv": 68.2901,
    "Yrr": 0.5254,
    "Zww": 42.0113,
    "Zqq": 6.5657,
    "Kpp": 0.0257,
    "Mww": 10.4591,
    "Mqq": 0.2654,
    "Nvv": 16.6919,
    "Nrr": 12.6974,
}
#: Table 5: relative CRLB [%] of the listed derivatives, (zigzag, designed robust).
PAPER_TABLE5 = {  # relative CRLB [%]: (zigzag, designed robust)
    "Xudot": (10.7198, 1.0563),
    "Yvdot": (0.4860, 0.0048),
    "Yrdot": (1.8185, 0.2147),
    "Nvdot": (3.8829, 0.0160),
    "Nrdot": (0.1000, 0.0051),
    "Xu": (0.2321, 0.0229),
    "Yv": (0.3157, 0.0132),
    "Yr": (0.2441, 0.0243),
    "Nv": (0.4798, 0.0207),
    "Nr": (0.0613, 0.0047),
    "Xuu": (0.278, 0.0232),
    "Yvv": (0.4879, 0.3651),
    "Yrr": (131.6082, 32.7524),
    "Nvv": (0.0775, 0.0588),
    "Nrr": (0.3687, 0.0761),
}
