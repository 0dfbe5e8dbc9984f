"""The published numbers of the SIL paper, for the report's side-by-side columns.

Papagiannis and Li, "Imitation Learning with Sinkhorn Distances": Gymnasium's
predecessor's MuJoCo ``-v2`` environments, 50 deterministic test episodes per policy,
every value a ``(mean, std)`` over those episodes (not over training seeds). The
environments are keyed by their name without the version (``"Hopper"``), so that the
``-v5`` runs of this project find them (:func:`env_name`).

The paper numbers its tables in source order: the expert returns come first. This
project's reports call the Sinkhorn-metric table Table 1, the return table Table 2, the
expert returns Table 3 and the ablation Table 4; each constant below names the paper's
table by its caption and label.
"""

from __future__ import annotations

__all__ = [
    "ABLATION",
    "EXPERT_RETURN",
    "METHODS",
    "RETURN",
    "SINKHORN_METRIC",
    "env_name",
    "published",
]

#: The methods of the paper's comparison tables, in their column order.
METHODS = ("bc", "gail", "airl", "sil")

#: The paper's table "Mean and standard deviation of the Sinkhorn distance between the
#: expert demonstrations and samples from imitator policies for BC, GAIL, AIRL and SIL"
#: (label tab:il-sinkhorn-policies; this project's Table 1): per environment and number
#: of expert trajectories, mean and std of BC, GAIL, AIRL and SIL. Two standard
#: deviations are printed without their decimal point in the paper ("0.036\pm0002",
#: "0.452\pm0094"); they are read as 0.002 and 0.094.
_SINKHORN_METRIC_TEXT = """
#                            BC            GAIL            AIRL             SIL
Hopper        2   0.467   0.009   0.098   0.003   0.069   0.001   0.073   0.001
Hopper        4   0.408   0.080   0.120   0.010   0.066   0.009   0.082   0.010
Hopper        8   0.300   0.029   0.074   0.004   0.068   0.006   0.071   0.005
Hopper       16   0.182   0.042   0.106   0.008   0.074   0.010   0.078   0.012
Hopper       32   0.157   0.084   0.071   0.008   0.072   0.009   0.089   0.008
HalfCheetah   2   1.043   0.058   0.940   0.181   0.577   0.157   0.546   0.138
HalfCheetah   4   0.791   0.096   0.633   0.095   0.630   0.091   0.620   0.101
HalfCheetah   8   0.841   0.071   0.702   0.095   0.708   0.054   0.700   0.052
HalfCheetah  16   0.764   0.166   0.670   0.128   0.671   0.112   0.688   0.131
HalfCheetah  32   0.717   0.129   0.695   0.113   0.699   0.091   0.685   0.083
Walker2d      2   0.474   0.023   0.067   0.008   0.034   0.005   0.080   0.004
Walker2d      4   0.694   0.011   0.067   0.006   0.036   0.002   0.079   0.005
Walker2d      8   0.335   0.004   0.069   0.005   0.036   0.003   0.063   0.003
Walker2d     16   0.199   0.013   0.061   0.004   0.037   0.005   0.102   0.007
Walker2d     32   0.196   0.098   0.052   0.003   0.042   0.004   0.147   0.003
Ant           2   0.843   0.033   0.344   0.068   0.164   0.006   0.158   0.008
Ant           4   0.684   0.159   0.165   0.119   0.163   0.008   0.157   0.014
Ant           8   0.996   0.029   0.159   0.016   0.164   0.019   0.155   0.012
Ant          16   0.724   0.149   0.225   0.106   0.173   0.062   0.165   0.022
Ant          32   0.452   0.094   0.176   0.029   0.172   0.020   0.173   0.018
Humanoid      8   0.336   0.089   0.386   0.011   1.015   0.015   0.379   0.296
Humanoid     16   0.290   0.086   0.428   0.027   1.034   0.017   0.182   0.011
Humanoid     32   0.182   0.028   0.162   0.144   1.026   0.015   0.250   0.180
"""

#: The paper's table "Mean and standard deviation of the reward metric performance of
#: imitator policies for BC, GAIL, AIRL and SIL" (label tab:il-policies; this project's
#: Table 2): the environment return, laid out as the Sinkhorn metric's.
_RETURN_TEXT = """
#                                BC                GAIL                AIRL                 SIL
Hopper        2    391.38     42.98   3341.27     38.96   3353.33      2.05   3376.70      2.45
Hopper        4    659.51    166.32   3206.85      1.56   3353.75      1.67   3325.66      4.24
Hopper        8   1094.39    145.93   3216.93      3.08   3369.17      3.04   3335.31      2.66
Hopper       16   2003.71    655.85   3380.97      2.16   3338.07      2.14   3376.55      2.65
Hopper       32   2330.82   1013.71   3333.93      1.47   3361.56      1.93   3326.52      3.62
HalfCheetah   2    -60.80     23.12    764.91    546.47   4467.83     61.13   4664.65     91.73
HalfCheetah   4   1018.68    236.13   5183.67    118.74   4578.84    102.92   4505.88    130.50
HalfCheetah   8   1590.73    279.05   4902.46    721.43   4686.22    147.89   4818.82    251.27
HalfCheetah  16   2434.30    733.29   4519.49    157.99   4783.79    197.27   4492.37    134.35
HalfCheetah  32   3598.98    558.70   4661.17    147.21   4633.48    116.89   4795.68    191.90
Walker2d      2    591.92     32.77   3509.37      8.08   3497.80      9.64   3566.32     16.11
Walker2d      4    314.77      9.21   3537.63      4.14   3496.61     10.94   3523.73     21.91
Walker2d      8    808.37      5.28   3394.15      4.74   3488.68     10.67   3420.13     16.38
Walker2d     16   1281.80     81.11   3444.96     23.99   3459.84      8.25   3557.51     11.67
Walker2d     32   1804.74   1154.36   3427.61      9.79   3495.04     17.18   3203.32     23.65
Ant           2    845.14    172.37   3443.87    716.61   5190.89     67.94   4981.70     50.89
Ant           4    897.54      2.14   4912.92    606.99   5182.42     65.70   5020.71     89.74
Ant           8    991.92      2.92   5112.21    102.23   5083.30     77.48   5112.55     62.87
Ant          16   1014.14    447.66   4854.87    895.63   5034.80    331.64   4935.33     87.15
Ant          32   2197.20    487.00   5009.60    247.43   5013.36    119.12   4581.27    123.75
Humanoid      8   1462.47   1139.19   1249.26    187.71   3897.47   1047.03   4456.09   2707.92
Humanoid     16   2100.93   1116.79    496.11    113.28   4396.01    433.63   6380.37     40.35
Humanoid     32   4807.86   1903.08   6252.73    570.72   1884.92    764.89   5593.19   1967.86
"""


def _parse(text: str) -> dict[str, dict[int, dict[str, tuple[float, float]]]]:
    """env -> trajectories -> method -> (mean, std), from one of the text tables."""
    out: dict = {}
    for line in text.strip().splitlines():
        if line.startswith("#"):
            continue
        env, traj, *numbers = line.split()
        values = [float(v) for v in numbers]
        out.setdefault(env, {})[int(traj)] = {
            m: (values[2 * k], values[2 * k + 1]) for k, m in enumerate(METHODS)
        }
    return out


#: Table 1 of this project (the paper's tab:il-sinkhorn-policies): env -> trajectories
#: -> method -> (mean, std) of the Sinkhorn metric.
SINKHORN_METRIC = _parse(_SINKHORN_METRIC_TEXT)

#: Table 2 of this project (the paper's tab:il-policies): env -> trajectories -> method
#: -> (mean, std) of the return.
RETURN = _parse(_RETURN_TEXT)

#: The paper's table "Performance of expert policies providing the demonstrations
#: trained using TRPO" (label tab:exp-per, the first table of the paper; this project's
#: Table 3): env -> (mean, std) of the expert's return.
EXPERT_RETURN: dict[str, tuple[float, float]] = {
    "Hopper": (3354.74, 1.87),
    "HalfCheetah": (4726.53, 133.12),
    "Walker2d": (3496.44, 8.79),
    "Ant": (5063.11, 337.50),
    "Humanoid": (6303.36, 97.71),
}

#: The paper's table "Mean and standard deviation of the reward and Sinkhorn metric
#: performance after re-training SIL with a fixed cosine transport cost" (label
#: tab:ablation; this project's Table 4): env -> trajectories -> {"return": (mean,
#: std), "sinkhorn": (mean, std)} of SIL with the fixed cost.
ABLATION: dict[str, dict[int, dict[str, tuple[float, float]]]] = {
    "Hopper": {
        2: {"return": (264.72, 1.28), "sinkhorn": (0.036, 0.007)},
        8: {"return": (520.88, 29.83), "sinkhorn": (0.552, 0.008)},
        32: {"return": (9.44, 0.31), "sinkhorn": (0.777, 0.007)},
    },
    "HalfCheetah": {
        2: {"return": (-1643.98, 198.31), "sinkhorn": (0.670, 0.141)},
        8: {"return": (-844.52, 267.42), "sinkhorn": (0.841, 0.035)},
        32: {"return": (-1220.92, 217.86), "sinkhorn": (0.424, 0.031)},
    },
    "Walker2d": {
        2: {"return": (60.64, 7.92), "sinkhorn": (0.538, 0.006)},
        8: {"return": (-2.39, 14.05), "sinkhorn": (0.487, 0.005)},
        32: {"return": (-11.38, 1.22), "sinkhorn": (0.466, 0.009)},
    },
    "Ant": {
        2: {"return": (1482.03, 480.99), "sinkhorn": (0.398, 0.090)},
        8: {"return": (607.87, 87.09), "sinkhorn": (0.419, 0.025)},
        32: {"return": (114.22, 123.24), "sinkhorn": (0.424, 0.031)},
    },
    "Humanoid": {
        8: {"return": (447.87, 31.26), "sinkhorn": (0.760, 0.011)},
        16: {"return": (505.47, 67.62), "sinkhorn": (0.789, 0.013)},
        32: {"return": (335.48, 65.14), "sinkhorn": (0.835, 0.012)},
    },
}


def env_name(env_id: str) -> str:
    """The environment's name without its version.

    Returns
    -------
    str
        ``"Hopper-v5"`` -> ``"Hopper"``; an id without a version is returned as is.

    Examples
    --------
    >>> env_name("HalfCheetah-v5")
    'HalfCheetah'
    """
    head, sep, tail = env_id.rpartition("-v")
    return head if sep and tail.isdigit() else env_id


def published(quantity: str, env_id: str, trajectories: int, method: str):
    """A published value for one environment, demonstration count and method.

    Parameters
    ----------
    quantity : {"sinkhorn", "return"}
        The Sinkhorn metric or the environment return.
    env_id : str
        Any version (``"Hopper-v5"`` finds the paper's Hopper-v2).
    trajectories : int
    method : str
        ``"bc"``, ``"gail"``, ``"airl"``, ``"sil"`` (Tables 1 and 2) or ``"sil-fixed"``
        (the ablation, Table 4).

    Returns
    -------
    tuple of (float, float) or None
        ``(mean, std)`` over the paper's 50 test episodes; None where the paper has no
        value.

    Examples
    --------
    >>> published("sinkhorn", "Hopper-v5", 4, "sil")
    (0.082, 0.01)
    >>> published("return", "Hopper-v5", 2, "sil-fixed")
    (264.72, 1.28)
    >>> published("return", "Hopper-v5", 3, "sil") is None
    True
    """
    if quantity not in ("sinkhorn", "return"):
        raise ValueError(f"quantity must be 'sinkhorn' or 'return', got {quantity!r}")
    env = env_name(env_id)
    if method == "sil-fixed":
        return ABLATION.get(env, {}).get(trajectories, {}).get(quantity)
    table = SINKHORN_METRIC if quantity == "sinkhorn" else RETURN
    return table.get(env, {}).get(trajectories, {}).get(method)
