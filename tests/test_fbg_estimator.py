"""FBG simulator, calibration and force estimator against ground truth."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from server.plant.fbg import (
    FbgConfig,
    FbgSimulator,
    GratingFault,
    InvalidToolLoads,
    ToolLoads,
    sensed_loads,
)
from server.plant.lab import lab_calibration as shared_lab_calibration
from server.sensing import (
    CalibrationError,
    FbgCalibration,
    ForceEstimator,
    InvalidToolGeometry,
    ToolGeometry,
    fit_set,
)

DT = 1e-3
L_I_II_M = 0.0245
BEND_SHAFT = np.array([0.0015, 0.0, -0.0035])
"""Tip offset from set I in the shaft frame: a bent snake, tip off the shaft axis."""
P_COMMON = np.eye(3) - np.ones((3, 3)) / 3


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def geometry(R: np.ndarray, n: np.ndarray | None = None) -> ToolGeometry:
    p_I = np.array([0.01, 0.02, 0.03])
    return ToolGeometry.on_straight_shaft(
        R,
        p_I,
        p_I + R @ BEND_SHAFT,
        l_I_II_m=L_I_II_M,
        twists_rad=(0.3, 1.1, -0.7),
        n_world_contact=n,
    )


def normal_at(R: np.ndarray, angle_rad: float, azimuth_rad: float) -> np.ndarray:
    """Unit vector at angle_rad from the shaft's +z (up the shaft), in the world."""
    s = math.sin(angle_rad)
    return R @ np.array([s * math.cos(azimuth_rad), s * math.sin(azimuth_rad), math.cos(angle_rad)])


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def tick(self, dt: float = DT) -> float:
        self.t += dt
        return self.t


def lab_calibration(sim: FbgSimulator, clock: Clock, n: int = 300) -> FbgCalibration:
    """Known tip loads on a straight tool in a jig; moments at II/III from the geometry."""
    cal = shared_lab_calibration(
        sim, geometry(np.eye(3)), n=n, t0=clock.tick(1.0 / sim.config.rate_hz)
    )
    clock.tick(n / sim.config.rate_hz)
    return cal


def tared_estimator(sim: FbgSimulator, clock: Clock) -> ForceEstimator:
    estimator = ForceEstimator(lab_calibration(sim, clock))
    g = geometry(np.eye(3))
    estimator.tare([sim.read(clock.tick(), g) for _ in range(100)])
    return estimator


def test_same_seed_gives_same_readings() -> None:
    g = geometry(np.eye(3))
    loads = ToolLoads(f_world_tip=np.array([0.003, -0.002, 0.001]))
    a, b, c = FbgSimulator(), FbgSimulator(), FbgSimulator(FbgConfig(seed=1))
    ra = [a.read(k * DT, g, loads).strain for k in range(5)]
    rb = [b.read(k * DT, g, loads).strain for k in range(5)]
    rc = [c.read(k * DT, g, loads).strain for k in range(5)]
    np.testing.assert_array_equal(ra, rb)
    assert not np.allclose(ra, rc)


def test_reading_is_held_between_interrogator_samples() -> None:
    sim = FbgSimulator(FbgConfig(rate_hz=500.0))
    g = geometry(np.eye(3))
    first = sim.read(0.0, g)
    assert sim.read(0.001, g) is first
    assert sim.read(0.002, g).t == 0.002


def test_sensed_loads_match_hand_moment_balance() -> None:
    g = ToolGeometry.on_straight_shaft(
        np.eye(3), np.zeros(3), np.array([0.0, 0.0, -0.004]), l_I_II_m=L_I_II_M
    )
    loads = ToolLoads(
        f_world_tip=np.array([0.005, 0.0, 0.002]),
        f_world_sclera=np.array([0.0, 0.1, 0.0]),
        p_world_sclera=g.p_world_sets[1] - np.array([0.0, 0.0, 0.012]),
    )
    transverse, axial = sensed_loads(g, loads)
    # Set I: only the tip force (the sclera is proximal to it).
    np.testing.assert_allclose(transverse[0], [0.005, 0.0])
    # τ = r × F: tip lever (0, 0, -0.0285) × (0.005, 0, 0) = (0, -1.425e-4, 0); sclera lever
    # (0, 0, -0.012) × (0, 0.1, 0) = (1.2e-3, 0, 0).
    np.testing.assert_allclose(transverse[1], [1.2e-3, -1.425e-4], atol=1e-12)
    np.testing.assert_allclose(transverse[2], [2.2e-3, -1.925e-4], atol=1e-12)
    np.testing.assert_allclose(axial, [0.002, 0.002, 0.002])


def test_true_gains_are_realistic_and_differ_between_sets() -> None:
    K = FbgSimulator().truth.K
    for j, nominal in enumerate((1e-3, 1e-2, 1e-2)):
        row_gains = np.linalg.norm(K[j], axis=1) / nominal
        assert np.all(np.abs(row_gains - 1.0) < 0.1)
        assert np.ptp(row_gains) > 1e-3
        # Gratings 120° apart: bending strain sums to about zero.
        assert np.linalg.norm(K[j].sum(axis=0)) < 0.1 * nominal
    assert not np.allclose(K[1], K[2])


@pytest.mark.parametrize("walk", [0.02, 2.0])
def test_calibration_recovers_gains(walk: float) -> None:
    sim = FbgSimulator(FbgConfig(temperature_walk_K_per_sqrt_s=walk))
    cal = lab_calibration(sim, Clock())
    for j in range(3):
        K, K_true = cal.K[j], sim.truth.K[j]
        # The part the estimator uses (common mode removed) is immune to thermal drift.
        rel_used = np.linalg.norm(P_COMMON @ (K - K_true)) / np.linalg.norm(P_COMMON @ K_true)
        assert rel_used < 0.01, (j, rel_used)
        if walk < 0.1:
            rel = np.linalg.norm(K - K_true) / np.linalg.norm(K_true)
            assert rel < 0.01, (j, rel)
            assert np.all(np.abs(cal.bias[j] - sim.truth.bias[j]) < 0.5e-6)


def test_calibration_rejects_loads_along_one_axis() -> None:
    pairs = [(np.array([0.001 * k, 0.0]), np.array([k, -k, 0.5 * k])) for k in range(10)]
    with pytest.raises(CalibrationError, match="span"):
        fit_set(pairs)


def test_tip_and_sclera_forces_under_noise_and_drift() -> None:
    sim = FbgSimulator(FbgConfig(seed=3, temperature_walk_K_per_sqrt_s=2.0))
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    T0 = sim.temperature_K
    rng = np.random.default_rng(7)
    tip_err, sclera_err, d_err = [], [], []
    for _ in range(2000):
        R = random_rotation(rng)
        n = normal_at(R, rng.uniform(math.radians(30), math.radians(90)), rng.uniform(0, 6.3))
        g = geometry(R, n)
        f_tip = rng.uniform(0.0, 0.010) * n
        d_II = rng.uniform(0.005, 0.020)
        f_s = rng.uniform(0.0, 0.150) * normal_at(R, math.pi / 2, rng.uniform(0, 6.3))
        loads = ToolLoads(f_tip, f_s, g.p_world_sets[1] - d_II * g.z_world_shaft)
        est = estimator.estimate(sim.read(clock.tick(), g, loads), g)
        assert est.healthy, est.fault_reason
        assert est.tip_model == "normal_contact"
        tip_err.append(np.linalg.norm(est.f_world_tip - f_tip))
        sclera_err.append(np.linalg.norm(est.f_world_sclera - f_s))
        if np.linalg.norm(f_s) > 0.05:
            assert est.sclera_distance_II_m is not None and est.p_world_sclera is not None
            d_err.append(est.sclera_distance_II_m - d_II)
            assert np.linalg.norm(est.p_world_sclera - loads.p_world_sclera) < 2e-3
    # The drift is real: uncorrected, each set's common mode would be worth more than 5 mN
    # (set I: strain / gain; II, III: moment / Δl).
    drift_strain = sim.config.thermal_strain_per_K * np.abs(sim.temperature_K - T0)
    drift_equivalent_N = drift_strain / np.array([1e-3, 1e-2 * 0.010, 1e-2 * 0.010])
    assert np.all(drift_equivalent_N > 0.005), drift_equivalent_N
    tip_rms_mN = 1e3 * math.sqrt(np.mean(np.square(tip_err)))
    sclera_rms_mN = 1e3 * math.sqrt(np.mean(np.square(sclera_err)))
    d_rms_mm = 1e3 * math.sqrt(np.mean(np.square(d_err)))
    assert tip_rms_mN <= 0.3, tip_rms_mN
    assert sclera_rms_mN <= 3.0, sclera_rms_mN
    assert d_rms_mm <= 0.5, d_rms_mm


def port_below_I(g: ToolGeometry, rng: np.random.Generator) -> np.ndarray:
    """A port on the shaft between set I and 1.5 mm above the tip (3.5 mm below set I)."""
    z = g.z_world_shaft
    lever = (g.p_world_sets[0] - g.p_world_tip) @ z
    return g.p_world_sets[0] - rng.uniform(0.2e-3, lever - 1.5e-3) * z


def test_a_port_below_set_i_gives_set_is_force_to_the_sclera() -> None:
    """The tool only just through the sclerotomy, the tip free: set I carries the sclera's
    force. Given the port, it is the sclera's; without, the old model put it on the tip."""
    sim = FbgSimulator(FbgConfig(seed=5))
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    rng = np.random.default_rng(9)
    sclera_err, blind_tip = [], []
    for _ in range(500):
        R = random_rotation(rng)
        g = geometry(R)
        port = port_below_I(g, rng)
        f_s = rng.uniform(0.0, 0.150) * normal_at(R, math.pi / 2, rng.uniform(0, 6.3))
        reading = sim.read(clock.tick(), g, ToolLoads(np.zeros(3), f_s, port))
        est = estimator.estimate(reading, msgspec.structs.replace(g, p_world_port=port))
        assert est.healthy and est.tip_model == "port_only", est.fault_reason
        assert est.tip_force_mN == 0.0
        sclera_err.append(np.linalg.norm(est.f_world_sclera - f_s))
        if np.linalg.norm(f_s) > 0.05:
            assert est.sclera_distance_II_m == pytest.approx((g.p_world_sets[1] - port) @ R[:, 2])
            assert est.p_world_sclera is not None
            np.testing.assert_allclose(est.p_world_sclera, port, atol=1e-9)
        blind = estimator.estimate(reading, g)
        blind_tip.append(abs(blind.tip_force_mN - 1e3 * np.linalg.norm(f_s)))
    assert 1e3 * math.sqrt(np.mean(np.square(sclera_err))) <= 0.5
    assert max(blind_tip) < 1.0  # Blind to the port, the tip got the sclera's force.


def test_a_port_below_set_i_and_a_tip_at_the_retina_are_unobservable() -> None:
    """With a contact normal the two cannot be told apart: each gets all of set I's force,
    the tip's as without the port, flagged as unobservable."""
    sim = FbgSimulator(FbgConfig(seed=6))
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    rng = np.random.default_rng(10)
    for _ in range(300):
        R = random_rotation(rng)
        n = normal_at(R, rng.uniform(math.radians(30), math.radians(90)), rng.uniform(0, 6.3))
        g = geometry(R, n)
        port = port_below_I(g, rng)
        f_tip = rng.uniform(0.0, 0.010) * n
        f_s = rng.uniform(0.0, 0.150) * normal_at(R, math.pi / 2, rng.uniform(0, 6.3))
        reading = sim.read(clock.tick(), g, ToolLoads(f_tip, f_s, port))
        est = estimator.estimate(reading, msgspec.structs.replace(g, p_world_port=port))
        assert est.healthy and est.tip_model == "port_unobservable" and est.low_observability
        across = f_tip + f_s - ((f_tip + f_s) @ R[:, 2]) * R[:, 2]
        assert est.sclera_force_mN == pytest.approx(1e3 * np.linalg.norm(across), abs=1.5)
        blind = estimator.estimate(reading, g)
        assert est.tip_force_mN == blind.tip_force_mN and blind.tip_model == "normal_contact"


def test_a_port_above_set_i_changes_nothing() -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    g = geometry(np.eye(3))
    port = g.p_world_sets[1] - 0.012 * g.z_world_shaft
    loads = ToolLoads(np.array([0.003, 0.001, 0.0]), np.array([0.0, 0.08, 0.0]), port)
    reading = sim.read(clock.tick(), g, loads)
    told = msgspec.structs.replace(g, p_world_port=port)
    a, b = estimator.estimate(reading, g), estimator.estimate(reading, told)
    np.testing.assert_array_equal(a.f_world_tip, b.f_world_tip)
    np.testing.assert_array_equal(a.f_world_sclera, b.f_world_sclera)


def test_without_normal_only_the_transverse_force_is_returned() -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    rng = np.random.default_rng(8)
    errors = []
    for _ in range(500):
        R = random_rotation(rng)
        g = geometry(R)
        f_tip = rng.uniform(-0.006, 0.006, 3)
        est = estimator.estimate(sim.read(clock.tick(), g, ToolLoads(f_tip)), g)
        assert est.tip_model == "transverse_only" and est.observability is None
        z = g.z_world_shaft
        assert abs(est.f_world_tip @ z) < 1e-12
        errors.append(np.linalg.norm(est.f_world_tip - (f_tip - (f_tip @ z) * z)))
    assert 1e3 * math.sqrt(np.mean(np.square(errors))) <= 0.3


def test_normal_near_shaft_axis_is_flagged_low_observability() -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    R = np.eye(3)
    n = normal_at(R, math.radians(5), 0.4)
    steep = geometry(R, n)
    est = estimator.estimate(sim.read(clock.tick(), steep, ToolLoads(0.005 * n)), steep)
    assert est.low_observability and est.tip_model == "transverse_only"
    assert est.observability == pytest.approx(math.sin(math.radians(5)))
    # Only the transverse 5 mN · sin 5° is seen: a lower bound, the monitor warns.
    assert est.tip_force_mN < 1.5
    oblique = geometry(R, normal_at(R, math.radians(45), 0.4))
    est = estimator.estimate(sim.read(clock.tick(), oblique), oblique)
    assert not est.low_observability and est.tip_model == "normal_contact"
    assert est.observability == pytest.approx(math.sin(math.radians(45)))


def test_pulling_tissue_gives_negative_signed_force() -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    R = np.eye(3)
    n = normal_at(R, math.radians(60), 1.0)
    g = geometry(R, n)
    ests = [
        estimator.estimate(sim.read(clock.tick(), g, ToolLoads(-0.005 * n)), g) for _ in range(50)
    ]
    assert np.mean([e.tip_signed_mN for e in ests]) == pytest.approx(-5.0, abs=0.2)
    assert np.mean([e.tip_force_mN for e in ests]) == pytest.approx(5.0, abs=0.2)


def test_tare_removes_grating_bias() -> None:
    sim = FbgSimulator()
    clock = Clock()
    cal = lab_calibration(sim, clock)
    estimator = ForceEstimator(FbgCalibration(K=cal.K, bias=np.zeros((3, 3))))
    g = geometry(np.eye(3), normal_at(np.eye(3), math.radians(50), 0.0))
    untared = estimator.estimate(sim.read(clock.tick(), g), g)
    assert untared.tip_force_mN > 5.0  # 20 µε bias ≈ 20 mN: taring is not optional
    estimator.tare([sim.read(clock.tick(), g) for _ in range(100)])
    tared = estimator.estimate(sim.read(clock.tick(), g), g)
    assert tared.tip_force_mN < 1.0


def test_track_rest_converges_to_the_bias() -> None:
    sim = FbgSimulator()
    clock = Clock()
    cal = lab_calibration(sim, clock)
    estimator = ForceEstimator(FbgCalibration(K=cal.K, bias=np.zeros((3, 3))))
    g = geometry(np.eye(3))
    for _ in range(3000):
        estimator.track_rest(sim.read(clock.tick(), g))
    residual = P_COMMON @ (estimator.bias - sim.truth.bias).T
    assert np.max(np.abs(residual[:, 0])) < 0.1e-6  # set I within 0.1 mN-equivalent


def test_nan_reading_is_a_fault_never_a_zero() -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    g = geometry(np.eye(3), normal_at(np.eye(3), math.radians(50), 0.0))
    sim.inject_fault("I", 2, "nan")
    est = estimator.estimate(sim.read(clock.tick(), g), g)
    assert not est.healthy
    assert [(f.kind, f.sets, f.grating) for f in est.faults] == [("non_finite", ("I",), 2)]
    assert math.isnan(est.tip_force_mN) and math.isnan(est.sclera_force_mN)
    sim.clear_faults()
    sim.inject_fault("III", 0, "nan")
    est = estimator.estimate(sim.read(clock.tick(), g), g)
    assert not est.healthy and math.isfinite(est.tip_force_mN)
    assert math.isnan(est.sclera_force_mN) and est.p_world_sclera is None


@pytest.mark.parametrize("kind", ["zero", "stuck"])
def test_dead_grating_is_detected_within_the_window(kind: GratingFault) -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    g = geometry(np.eye(3), normal_at(np.eye(3), math.radians(50), 0.0))
    for _ in range(500):
        assert estimator.estimate(sim.read(clock.tick(), g), g).healthy
    sim.inject_fault("I", 1, kind)
    window = estimator.config.stuck_window
    first_fault = None
    for k in range(1, window + 5):
        est = estimator.estimate(sim.read(clock.tick(), g), g)
        if not est.healthy:
            first_fault = k
            break
    # "stuck" holds the last good value, which is already in the window.
    assert first_fault == (window - 1 if kind == "stuck" else window)
    assert [(f.kind, f.sets, f.grating) for f in est.faults] == [("stuck", ("I",), 1)]
    assert math.isnan(est.tip_force_mN)


def test_held_readings_do_not_look_stuck() -> None:
    sim = FbgSimulator(FbgConfig(rate_hz=100.0))
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    g = geometry(np.eye(3))
    for _ in range(500):  # 1 kHz loop, 100 Hz interrogator: each sample is seen 10 times
        assert estimator.estimate(sim.read(clock.tick(), g), g).healthy


def test_dead_grating_under_sclera_load_breaks_the_model_early() -> None:
    sim = FbgSimulator()
    clock = Clock()
    estimator = tared_estimator(sim, clock)
    R = np.eye(3)
    n = normal_at(R, math.radians(50), 0.0)
    g = geometry(R, n)
    loads = ToolLoads(
        0.004 * n,
        np.array([0.0, 0.08, 0.0]),
        g.p_world_sets[1] - 0.012 * g.z_world_shaft,
    )
    for _ in range(200):
        assert estimator.estimate(sim.read(clock.tick(), g, loads), g).healthy
    sim.inject_fault("II", 0, "zero")
    kinds = []
    for _ in range(10):
        est = estimator.estimate(sim.read(clock.tick(), g, loads), g)
        kinds.append({f.kind for f in est.faults})
    persistence = estimator.config.consistency_persistence
    assert kinds[persistence - 1] == {"model_inconsistent"}
    assert all(not k for k in kinds[: persistence - 1])
    assert math.isnan(est.sclera_force_mN) and est.sclera_distance_II_m is None
    assert math.isfinite(est.tip_force_mN)


def test_geometry_is_validated() -> None:
    with pytest.raises(InvalidToolGeometry, match="rotation"):
        geometry(np.diag([1.0, 1.0, 2.0]))
    with pytest.raises(InvalidToolGeometry, match="ordered"):
        ToolGeometry.on_straight_shaft(np.eye(3), np.zeros(3), np.zeros(3), l_I_II_m=-0.01)
    with pytest.raises(InvalidToolGeometry, match="unit"):
        geometry(np.eye(3), np.array([0.0, 0.0, 2.0]))
    with pytest.raises(InvalidToolGeometry, match="Δl"):
        FbgSimulator().read(
            0.0,
            ToolGeometry.on_straight_shaft(
                np.eye(3), np.zeros(3), np.zeros(3), l_I_II_m=0.02, l_II_III_m=0.02
            ),
        )


def test_geometry_tolerances_hold_at_their_limits() -> None:
    """Just inside each tolerance is accepted, just outside rejected."""
    R = random_rotation(np.random.default_rng(11))
    x, z = R[:, 0], R[:, 2]
    p_I = np.array([0.01, 0.02, 0.03])

    def build(
        R_I: np.ndarray = R,
        R_II: np.ndarray = R,
        R_III: np.ndarray = R,
        p_II: np.ndarray = p_I + 0.02 * z,
        tip: np.ndarray = p_I - 0.001 * z,
        n: np.ndarray | None = None,
    ) -> ToolGeometry:
        return ToolGeometry(
            np.stack([R_I, R_II, R_III]), np.stack([p_I, p_II, p_I + 0.03 * z]), tip, n
        ).checked()

    def tilted(cos: float) -> np.ndarray:
        s = math.sqrt(1.0 - cos * cos)
        return R @ np.array([[1.0, 0.0, 0.0], [0.0, cos, -s], [0.0, s, cos]])

    build(p_II=p_I + 0.02 * z + 0.999e-6 * x)
    with pytest.raises(InvalidToolGeometry, match="p_world_II is not on the shaft axis"):
        build(p_II=p_I + 0.02 * z + 1.001e-6 * x)
    build(R_III=tilted(1.0 - 0.999e-6))
    with pytest.raises(InvalidToolGeometry, match="R_world_III z axis"):
        build(R_III=tilted(1.0 - 1.001e-6))
    build(n=np.array([0.0, 0.0, 1.0 + 0.999e-6]))
    with pytest.raises(InvalidToolGeometry, match="unit"):
        build(n=np.array([0.0, 0.0, 1.0 + 1.001e-6]))
    # np.allclose's rtol widens the diagonal of R^T R to 1e-6 + 1e-5.
    build(R_I=R @ np.diag([1.0 + 5e-6, 1.0, 1.0]))
    with pytest.raises(InvalidToolGeometry, match="R_world_I is not a proper rotation"):
        build(R_I=R @ np.diag([1.0 + 6e-6, 1.0, 1.0]))
    with pytest.raises(InvalidToolGeometry, match="R_world_II is not a proper rotation"):
        build(R_II=R @ np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InvalidToolGeometry, match="non-finite"):
        build(tip=np.array([0.0, math.inf, 0.0]))
    with pytest.raises(InvalidToolGeometry, match="shape"):
        ToolGeometry(np.eye(3), np.zeros((3, 3)), np.zeros(3)).checked()


def test_checked_geometry_is_a_read_only_float_copy() -> None:
    """Byte-swapped or int arrays, which numpy converts, give the same geometry and readings."""
    R = random_rotation(np.random.default_rng(12))
    n = normal_at(R, math.radians(50), 0.3)
    native = geometry(R, n)
    swapped = ToolGeometry(
        native.R_world_sets.astype(">f8"),
        native.p_world_sets.astype(">f8"),
        native.p_world_tip.astype(">f8"),
        n.astype(">f8"),
    ).checked()
    for g in (native, swapped):
        for array in (g.R_world_sets, g.p_world_sets, g.p_world_tip, g.n_world_contact):
            assert array is not None and array.dtype == np.float64 and not array.flags.writeable
    f_s = 0.05 * normal_at(R, math.pi / 2, 1.0)
    loads = ToolLoads(0.005 * n, f_s, native.p_world_sets[1] - 0.012 * native.z_world_shaft)
    for a, b in zip(sensed_loads(native, loads), sensed_loads(swapped, loads), strict=True):
        np.testing.assert_array_equal(a, b)
    native_strain, swapped_strain = (
        FbgSimulator().read(0.0, g, loads).strain for g in (native, swapped)
    )
    np.testing.assert_array_equal(native_strain, swapped_strain)
    eye = np.eye(3, dtype=int)
    g = ToolGeometry(
        np.stack([eye] * 3), np.array([[0, 0, 0], [0, 0, 2], [0, 0, 3]]), np.array([0, 0, -1])
    ).checked()
    assert g.dl_m == 1.0 and g.R_world_sets.dtype == np.float64
    R_in = np.stack([R] * 3)
    g = ToolGeometry(R_in, native.p_world_sets, native.p_world_tip).checked()
    R_in[0, 0, 0] = 5.0
    assert g.R_world_sets[0, 0, 0] == R[0, 0]


def test_a_sclera_force_needs_its_point() -> None:
    with pytest.raises(InvalidToolLoads, match="needs p_world_sclera"):
        ToolLoads(f_world_sclera=np.array([0.0, 0.1, 0.0]))
    ToolLoads(f_world_sclera=np.array([0.0, -0.0, 0.0]))
