"""Reference values of shared/airframes/ZAGI.md (copied as test expectations, not a model)."""

import numpy as np

TRIM_ALPHA_DEG = 10.709
TRIM_ELEVATOR_DEG = -22.793
TRIM_THROTTLE = 0.7161

DERIVATIVES = {
    "Xu": -0.42878, "Xw": 0.50676, "Zu": -1.55391, "Zw": -4.48581, "Zq": -0.60321,
    "Mu": 0.0, "Mw": -6.40902, "Mq": -2.60850, "Mwdot": 0.0, "Xde": 0.0, "XdT": 7.18483,
    "Zde": -4.12795, "ZdT": -1.35877, "Mde": -44.0986, "MdT": 0.0, "Yb": -1.11518,
    "Yp": 0.0, "Yr": 0.0, "Lb": -8.25135, "Lp": -5.32651, "Lr": 1.53077, "Nb": 1.40589,
    "Np": 0.79880, "Nr": -0.29756, "Lda": 48.4092, "Nda": -9.37097, "Ydr": 0.0,
    "Ldr": 0.0, "Ndr": 0.0,
}  # fmt: skip

A_LON = np.array([
    [-0.42878, 0.50676, 0.0, -9.81, 0],
    [-1.55391, -4.48581, 12.0, 0, 0],
    [0.0, -6.40902, -2.60850, 0, 0],
    [0, 0, 1, 0, 0],
    [0, -1, 0, 12.0, 0],
])  # fmt: skip
B_LON = np.array([[0, 7.18483], [-4.12795, -1.35877], [-44.09856, 0], [0, 0], [0, 0]])
A_LAT = np.array([
    [-0.09293, 0, -1.0, 0.8175],
    [-8.25135, -5.32651, 1.53077, 0],
    [1.40589, 0.79880, -0.29756, 0],
    [0, 1, 0, 0],
])  # fmt: skip
B_LAT = np.array([[0, 0], [48.4092, 0], [-9.37097, 0], [0, 0]])

AD_LON = np.array([
    [0.95457, 0.04361, -0.01955, -0.95911, 0],
    [-0.10797, 0.39058, 0.73986, 0.06123, 0],
    [0.03653, -0.39406, 0.50889, -0.01305, 0],
    [0.00133, -0.02388, 0.07830, 0.99966, 0],
    [0.00666, -0.08159, 0.00725, 1.19774, 1],
])  # fmt: skip
BD_LON = np.array([
    [0.01945, 0.69938], [-2.26770, -0.14159], [-3.35445, 0.04200], [-0.18755, 0.00143],
    [0.00957, 0.00757],
])  # fmt: skip
AD_LAT = np.array([
    [0.98381, 0.00011, -0.09783, 0.08118],
    [-0.62713, 0.59130, 0.15104, -0.02810],
    [0.11037, 0.06107, 0.96982, 0.00489],
    [-0.03438, 0.07768, 0.00759, 0.99902],
])  # fmt: skip
BD_LAT = np.array([[0.04637, 0], [3.68949, 0], [-0.76139, 0], [0.20206, 0]])

RUDDER_COLUMN = np.array([0, 0, 0, 0, 0, 0.2399, -2.0003, -13.41, 0])

# mode: (real, imag, wn, zeta) as printed (3-4 significant digits)
MODES = {
    "short period": (-3.580, 8.713, 9.42, 0.38),
    "phugoid": (-0.181, 1.033, 1.05, 0.17),
    "dutch roll": (-0.066, 1.169, 1.17, 0.057),
    "roll": (-5.552, 0.0, None, None),
    "spiral": (-0.0326, 0.0, None, None),
    "altitude": (0.0, 0.0, None, None),
}
ROLL_TAU = 0.18


def block(lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    """Assemble the 9-state block-diagonal matrix of eq. A-3."""
    out = np.zeros((lon.shape[0] + lat.shape[0], lon.shape[1] + lat.shape[1]))
    out[: lon.shape[0], : lon.shape[1]] = lon
    out[lon.shape[0] :, lon.shape[1] :] = lat
    return out
