"""Offline design (paper sections 3.1-3.4): closed forms and cross-method checks."""

from __future__ import annotations

import math

import numpy as np
import pytest
from racfmu.design import (
    augment,
    certify_gain,
    check_controllable,
    eq19_gamma,
    gain_lmi_gamma,
    lqr_gain,
    lyapunov_P,
    reference_matrix,
    synthesize_krc,
    ultimate_bound,
)
from racfmu.design.norms import hinf_norm, hinf_norm_sweep, sigma_max
from racfmu.errors import ModelError, UncontrollableError

PAPER_KX = np.array([-0.7406, 1.1521, 0.7718, -0.5157])
PAPER_KRC = np.array([17.9856, 251.507, 56.988, -181.7316])


def test_augmentation_eq4(model):
    """eq. 3-4: A = [[Ap, 0], [-Cp, 0]], B = [Bp; 0], Br = [0; I], C = [Cp, 0]."""
    p = model.plant
    aug = augment(p.Ap, p.Bp, p.Cp)
    assert aug.A.shape == (4, 4)
    np.testing.assert_array_equal(aug.A[:3, :3], p.Ap)
    np.testing.assert_array_equal(aug.A[3, :3], -p.Cp)
    np.testing.assert_array_equal(aug.A[:, 3], 0.0)
    np.testing.assert_array_equal(aug.B.ravel(), [-0.0573, 0.0, -3.5352, 0.0])
    np.testing.assert_array_equal(aug.Br.ravel(), [0, 0, 0, 1])
    np.testing.assert_array_equal(aug.C.ravel(), [0, 1, 0, 0])


@pytest.mark.parametrize("a,b,q,r", [(1.0, 1.0, 1.0, 1.0), (-2.0, 0.5, 3.0, 0.2), (0.3, -4, 2, 5)])
def test_scalar_lqr_closed_form(a, b, q, r):
    """eq. 7 via LQR: scalar Riccati 2 a S - S^2 b^2 / r + q = 0, u = -b S / r x."""
    S = (a * r + np.sqrt(a**2 * r**2 + q * b**2 * r)) / b**2
    k = lqr_gain(np.array([[a]]), np.array([[b]]), np.array([q]), r)
    assert k[0] == pytest.approx(-b * S / r, rel=1e-10)
    assert a + b * k[0] < 0


def test_lqr_on_augmented_gtm_is_stabilizing(model):
    """eq. 7: the LQR option on the augmented GTM pair gives a Hurwitz A_m."""
    p = model.plant
    aug = augment(p.Ap, p.Bp, p.Cp)
    Kx = lqr_gain(aug.A, aug.B, np.array([1.0, 1.0, 1.0, 0.27]), 1.0)
    assert np.all(np.linalg.eigvals(aug.A + aug.B @ Kx[None]).real < 0)


def test_paper_kx_gives_hurwitz_Am(model):
    """eq. 5/7: A_m = A + B Kx^T with the published Kx is Hurwitz."""
    p = model.plant
    aug = augment(p.Ap, p.Bp, p.Cp)
    Am = reference_matrix(aug, PAPER_KX)
    assert np.max(np.linalg.eigvals(Am).real) < -0.5


def test_non_hurwitz_Am_is_rejected(model):
    p = model.plant
    aug = augment(p.Ap, p.Bp, p.Cp)
    with pytest.raises(ModelError, match="Kx: expected A_m = A \\+ B Kx\\^T Hurwitz"):
        reference_matrix(aug, np.zeros(4))


def test_uncontrollable_pair_is_rejected():
    with pytest.raises(UncontrollableError, match="rank 1, expected 2"):
        check_controllable(np.diag([-1.0, -2.0]), np.array([[1.0], [0.0]]))


def test_lyapunov_identity(design):
    """eq. 10's P: A_m^T P + P A_m = -I, P = P^T > 0."""
    P, Am = design.P, design.Am
    np.testing.assert_allclose(Am.T @ P + P @ Am, -np.eye(4), atol=1e-10)
    np.testing.assert_allclose(P, P.T)
    assert np.min(np.linalg.eigvalsh(P)) > 0
    np.testing.assert_allclose(lyapunov_P(Am, 2.0), 2.0 * P, rtol=1e-10)


def test_hinf_norm_first_order_closed_form():
    """||1 / (s + a)||inf = 1 / a at omega = 0."""
    norm, w = hinf_norm(np.array([[-4.0]]), np.array([[1.0]]), np.array([[1.0]]))
    assert norm == pytest.approx(0.25, rel=1e-9)


def test_hinf_norm_second_order_resonance_closed_form():
    """omega_n^2 / (s^2 + 2 zeta omega_n s + omega_n^2): peak 1 / (2 zeta sqrt(1 - zeta^2))."""
    zeta, wn = 0.05, 3.0
    A = np.array([[0.0, 1.0], [-wn**2, -2 * zeta * wn]])
    B = np.array([[0.0], [wn**2]])
    C = np.array([[1.0, 0.0]])
    norm, w = hinf_norm(A, B, C)
    peak, w_peak = 1 / (2 * zeta * np.sqrt(1 - zeta**2)), wn * np.sqrt(1 - 2 * zeta**2)
    assert norm == pytest.approx(peak, rel=1e-8)
    assert w == pytest.approx(w_peak, rel=1e-4)
    # the second method, a log grid refined around its best point, finds the same peak
    norm_s, w_s = hinf_norm_sweep(A, B, C)
    assert norm_s == pytest.approx(peak, rel=1e-6) and norm_s <= peak * (1 + 1e-12)  # 1.3e-7
    assert w_s == pytest.approx(w_peak, rel=1e-4)
    # a slow resonance (0.3 rad/s) is inside the sweep's range too
    A2 = np.array([[0.0, 1.0], [-0.09, -2 * zeta * 0.3]])
    norm_2, w_2 = hinf_norm_sweep(A2, np.array([[0.0], [0.09]]), C)
    assert norm_2 == pytest.approx(peak, rel=1e-6)
    assert w_2 == pytest.approx(0.3 * np.sqrt(1 - 2 * zeta**2), rel=1e-4)
    # a peak at w = 0 (first order, as in test_hinf_norm_first_order_closed_form)
    assert hinf_norm_sweep(np.array([[-4.0]]), np.array([[1.0]]), np.array([[1.0]])) == \
        pytest.approx((0.25, 0.0))


def test_hinf_bisection_matches_modal_frequency_response(design):
    """Two independent evaluations of eq. 15's norm at Lambda = 0.5: Hamiltonian
    bisection vs a dense sweep of the modal form G(jw) = V (jw - D)^-1 V^-1 B."""
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    Acl = design.Am + 0.5 * B @ design.paper_Krc[None]
    norm, w_peak = hinf_norm(Acl, B, np.eye(4))
    lam, V = np.linalg.eig(Acl)
    Vinv_B = np.linalg.solve(V, B).ravel()
    w = np.concatenate([np.linspace(0.0, 3 * w_peak, 20001), np.logspace(-3, 4, 2001)])
    G = (V[None] * (Vinv_B[None] / (1j * w[:, None] - lam[None]))[:, None, :]).sum(-1)
    modal_peak = np.linalg.norm(G, axis=1).max()
    assert modal_peak <= norm * (1 + 1e-9)
    assert modal_peak == pytest.approx(norm, rel=1e-5)
    assert sigma_max(Acl, B, np.eye(4), w_peak) == pytest.approx(norm, rel=1e-9)


def test_theorem1_as_printed_is_degenerate(design):
    """eq. 16/21 as printed: K_rc = 0 and nu = 1 / ||(sI - A_m)^-1 B||inf^2 (bounded real
    lemma), so with sigma = eps = 1 gamma^-2 = nu - eps sigma^2 < 0 (docs/design.md section 6)."""
    t1 = design.theorem1
    assert np.linalg.norm(t1.Krc) < 1e-6
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    g_open, _ = hinf_norm(design.Am, B, np.eye(4))
    assert t1.nu == pytest.approx(1.0 / g_open**2, rel=1e-5)  # measured 2.2e-7 (margin 1e-7)
    assert t1.gamma_inv_sq < 0
    assert t1.gamma is None


def test_theorem1_any_nonzero_krc_only_shrinks_nu(model, design):
    """K_rc enters eq. 17 only through eps^-1 K_rc^T K_rc >= 0: fixing K_rc != 0 can only
    lower the best nu (checked by re-solving with the paper's gain fixed)."""
    import cvxpy as cp

    Am, n = design.Am, 4
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    s = model.design
    P = cp.Variable((n, n), symmetric=True)
    mu = cp.Variable()
    k = (PAPER_KRC / 100.0).reshape(1, -1)
    lmi = cp.bmat([[Am.T @ P + P @ Am, P @ B, np.eye(n), k.T],
                   [B.T @ P, -mu * np.eye(1), np.zeros((1, n)), np.zeros((1, 1))],
                   [np.eye(n), np.zeros((n, 1)), -np.eye(n), np.zeros((n, 1))],
                   [k, np.zeros((1, 1)), np.zeros((1, n)), -s.eps * np.eye(1)]])
    prob = cp.Problem(cp.Minimize(mu), [P >> 1e-7 * np.eye(n), 0.5 * (lmi + lmi.T) << 0])
    prob.solve(solver=cp.CLARABEL)
    # (K_rc scaled by 1/100: the paper's own gain makes the problem infeasible outright)
    assert prob.status == cp.OPTIMAL  # measured: nu = 1/mu = 0.0618 < 0.2595
    assert 1.0 / mu.value < design.theorem1.nu


def test_synthesized_krc_against_independent_certificate(design):
    """Well-posed eq. 15 synthesis: the measured max_Lambda ||T_we||inf (Hamiltonian
    bisection and a refined sweep) is at or below both LMI bounds, and the closed loop is
    stable with its fastest pole inside the stated disk."""
    cert = design.certificate
    assert cert.stable
    assert cert.hinf_norm <= design.gamma_we * (1 + 1e-6)
    assert cert.hinf_norm <= design.synthesis.gamma * (1 + 1e-6)
    assert cert.hinf_norm_sweep == pytest.approx(cert.hinf_norm, rel=1e-6)
    assert cert.fastest_pole <= design.max_pole_radius * (1 + 1e-6)
    # the bound is not vacuous: it is tight to within 1 % of the measured norm
    assert design.gamma_we <= 1.01 * cert.hinf_norm


def test_paper_krc_certificate(design):
    """The paper's K_rc: stable on Lambda in [0.5, 1]; eq. 20 bound with a common P is at
    or above the measured norm; eq. 19 fails with the adaptive-law (Lyapunov) P."""
    pc = design.paper_certificate
    assert pc.stable
    assert pc.hinf_norm <= design.paper_gamma * (1 + 1e-6)
    assert 0.015 < pc.hinf_norm < 0.04
    assert all(v is None for v in design.paper_eq19_gamma.values())


def test_eq19_gamma_closed_form_matches_bisection():
    """eq. 19 with the P of the Riccati equality reproduces ||T||inf (bounded real lemma)."""
    import scipy.linalg as sla

    A = np.array([[-1.0, 2.0], [0.0, -3.0]])
    B = np.array([[1.0], [1.0]])
    norm, _ = hinf_norm(A, B, np.eye(2))
    gamma = 1.2 * norm
    # stabilizing solution of A^T P + P A + gamma^-2 P B B^T P + 1.05 I = 0, so that
    # eq. 19 (with C_e^T C_e = I) holds strictly
    P = sla.solve_continuous_are(A, B, 1.05 * np.eye(2), -np.eye(1) * gamma**2)
    g = eq19_gamma(P, A, B)
    assert g is not None and norm <= g <= gamma * (1 + 1e-8)


def test_gain_lmi_gamma_with_zero_gain_equals_open_norm(model, design):
    """eq. 20 with K_rc = 0 on one vertex is the bounded real lemma for A_m."""
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    g, P, info = gain_lmi_gamma(design.Am, B, np.zeros(4), (1.0,), model.design)
    norm, _ = hinf_norm(design.Am, B, np.eye(4))
    assert g == pytest.approx(norm, rel=1e-3)
    assert info["solver"] == "CLARABEL"


def test_synthesis_with_scs_agrees(model, design):
    """Second solver on the same LMI: SCS reaches the CLARABEL optimum within 2 %."""
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    syn = synthesize_krc(design.Am, B, model.design, solver="SCS")
    assert syn.gamma == pytest.approx(design.synthesis.gamma, rel=0.02)
    cert = certify_gain(design.Am, B, syn.Krc, model.design.Lambda_range)
    assert cert.stable


def test_ultimate_bound_eq27_31_by_hand(design):
    """eq. 27-31 recomputed by hand for a diagonal case."""
    Am = np.diag([-1.0, -2.0])
    B = np.array([[1.0], [0.0]])
    P = np.diag([1.0, 0.5])
    ub = ultimate_bound(P, Am, B, np.zeros(2), (0.5, 1.0), d0=0.1, lambda_tilde_0=2.0,
                        theta_tilde_0=1.0, sigma=1.0, rho_lambda=4.0, rho_theta=1.0)
    # Q = -(Am P + P Am) = diag(2, 2): alpha = 2 * 1 * 0.1 / 2
    assert ub["valid"]
    assert ub["alpha"] == pytest.approx(0.1)
    assert ub["c0"] == pytest.approx(4.0 / 4.0 + 1.0 / 1.0)
    assert ub["beta"] == pytest.approx(np.sqrt((1.0 * 0.01 + 2.0) / 0.5))


def test_ultimate_bound_invalid_when_Q_indefinite(design):
    ub = design.ultimate["paper_Krc_with_adaptive_law_P"]
    assert ub["valid"] is False and ub["lambda_min_Q"] < 0
    assert design.ultimate["synthesized_Krc_with_its_P"]["valid"]


def test_sweep_is_a_lower_bound_of_bisection(design):
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    a, _ = hinf_norm(design.Am, B, np.eye(4))
    b, _ = hinf_norm_sweep(design.Am, B, np.eye(4))
    assert b <= a * (1 + 1e-9)
    assert b == pytest.approx(a, rel=1e-6)


def test_certify_gain_closed_form():
    """eq. 15 measured on a diagonal loop: A_m = diag(-2, -0.5), B = e1, K_rc = [-1, 0]
    gives A_m + Lambda B K_rc = diag(-2 - Lambda, -0.5), so (sI - A_cl)^-1 B = [1/(s + 2 +
    Lambda), 0]: the norm is 1/(2 + Lambda), largest at Lambda_min = 0.5 (0.4, at w = 0);
    the fastest pole is 2 + Lambda_max = 3. A destabilizing gain is reported unstable."""
    Am, B = np.diag([-2.0, -0.5]), np.array([[1.0], [0.0]])
    cert = certify_gain(Am, B, np.array([-1.0, 0.0]), (0.5, 1.0))
    assert cert.hinf_norm == pytest.approx(0.4, rel=1e-7)
    assert cert.hinf_norm_sweep == pytest.approx(0.4, rel=1e-6)
    assert cert.worst_Lambda == 0.5 and cert.omega_peak == pytest.approx(0.0, abs=1e-6)
    assert cert.stable and cert.fastest_pole == pytest.approx(3.0)
    assert cert.eigenvalues == {"Lambda_min": [[-2.5, 0.0], [-0.5, 0.0]],
                                "Lambda_max": [[-3.0, 0.0], [-0.5, 0.0]]}
    # K_rc = [2.5, 0]: A_cl[0, 0] = -2 + 2.5 Lambda is stable at 0.5, unstable at 1
    assert not certify_gain(Am, B, np.array([2.5, 0.0]), (0.5, 1.0)).stable


@pytest.mark.parametrize("Lambda_range,valid", [((0.5, 1.0), True), ((0.5, 2.0), False)])
def test_ultimate_bound_closed_form(Lambda_range, valid):
    """eq. 25-31 on a diagonal loop: A_m = -2 I, B = e1, K_rc = [-1, 0], P = diag(1, 3):
    Q = -(A_cl^T P + P A_cl) = diag(2 (2 + Lambda), 12), lambda_min(Q) = 5 at Lambda = 0.5;
    alpha = 2 lambda_max(P) d0 / lambda_min(Q) (eq. 27), c0 = sigma (lt^2/rho_l + tt^2/rho_t),
    beta = sqrt((lambda_max(P) alpha^2 + c0) / lambda_min(P)) (eq. 31). With K_rc = [1, 0]
    and Lambda up to 2, Q[0, 0] = 2 (2 - Lambda) reaches 0: not positive definite, no bound."""
    Am, B, P = -2.0 * np.eye(2), np.array([[1.0], [0.0]]), np.diag([1.0, 3.0])
    k = np.array([-1.0, 0.0]) if valid else np.array([1.0, 0.0])
    d0, lt, tt, sigma, rl, rt = 0.3, 0.7, 1.1, 1.5, 2.0, 4.0
    out = ultimate_bound(P, Am, B, k, Lambda_range, d0, lt, tt, sigma, rl, rt)
    assert out["lambda_max_P"] == 3.0 and out["lambda_min_P"] == 1.0
    assert (out["d0"], out["lambda_tilde_0"], out["theta_tilde_0"]) == (d0, lt, tt)
    assert (out["sigma"], out["rho_lambda"], out["rho_theta"]) == (sigma, rl, rt)
    assert out["valid"] is valid
    if not valid:
        assert out["lambda_min_Q"] == pytest.approx(0.0, abs=1e-12)
        assert out["alpha"] is None and out["beta"] is None and out["c0"] is None
        return
    assert out["lambda_min_Q"] == pytest.approx(5.0)
    alpha = 2 * 3.0 * d0 / 5.0
    c0 = sigma * lt**2 / rl + sigma * tt**2 / rt
    assert out["alpha"] == pytest.approx(alpha)
    assert out["c0"] == pytest.approx(c0)
    assert out["beta"] == pytest.approx(math.sqrt((3.0 * alpha**2 + c0) / 1.0))


@pytest.mark.parametrize("P_source,fmu_Krc", [("lyapunov", "paper"), ("lmi", "synthesized")])
def test_run_design_with_lqr_kx_and_q_p(model, P_source, fmu_Krc):
    """The whole design (eq. 4-7, 10, 15-21, 25-31) from non-default settings, checked
    with scipy's own solvers: K_x = -R^-1 B^T X of the CARE (eq. 7, the paper's sign),
    A_m = A + B K_x^T (eq. 5), P solves A_m^T P + P A_m = -q_P I (eq. 10) or is the
    synthesis' X^-1, and to_json() reports those numbers and the ultimate bound of the P in use."""
    import dataclasses

    import scipy.linalg as sla
    from racfmu.design import parameter_error_bounds, run_design

    s = dataclasses.replace(model.design, baseline_source="lqr", q_P=4.0, P_source=P_source,
                            fmu_Krc=fmu_Krc)
    d = run_design(dataclasses.replace(model, design=s))
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    Q = np.diag(s.Q) if np.ndim(s.Q) == 1 else s.Q
    X = sla.solve_continuous_are(aug.A, aug.B, Q, np.array([[s.R]]))
    Kx = -(aug.B.T @ X / s.R).ravel()
    np.testing.assert_allclose(d.Kx, Kx, rtol=1e-8)
    np.testing.assert_allclose(d.Am, aug.A + aug.B @ Kx.reshape(1, -1), rtol=1e-8, atol=1e-12)
    if P_source == "lyapunov":
        P = sla.solve_continuous_lyapunov(d.Am.T, -4.0 * np.eye(4))
    else:
        P = d.synthesis.P
    np.testing.assert_allclose(d.P, P, rtol=1e-8, atol=1e-12)
    j = d.to_json()
    assert (j["Kx_source"], j["P_source"]) == ("lqr", P_source)
    np.testing.assert_allclose(j["Kx"], Kx, rtol=1e-8)
    np.testing.assert_allclose(j["P"], P, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(j["Krc"], d.synthesis.Krc)
    ev = np.linalg.eigvals(d.Am)
    np.testing.assert_allclose(sorted(z[0] for z in j["Am_eigenvalues"]), sorted(ev.real))
    assert j["Lambda_range"] == list(s.Lambda_range)
    assert j["paper"]["Krc"] == s.Krc_paper.tolist()
    lt, tt = parameter_error_bounds(model.plant, Kx, s)
    p = model.plant
    for key, (PP, k) in {"synthesized_Krc_with_adaptive_law_P": (P, d.synthesis.Krc),
                         "paper_Krc_with_adaptive_law_P": (P, s.Krc_paper),
                         "synthesized_Krc_with_its_P": (d.synthesis.P, d.synthesis.Krc)}.items():
        want = ultimate_bound(PP, d.Am, aug.B, k, s.Lambda_range, p.d0, lt, tt, s.sigma,
                              s.rho_lambda, s.rho_theta)
        got = j["ultimate_bound"][key]
        assert got.keys() == want.keys(), key
        for name, value in want.items():
            assert got[name] == (value if isinstance(value, bool) or value is None
                                 else pytest.approx(value, rel=1e-9)), (key, name)
    cert = certify_gain(d.Am, aug.B, d.synthesis.Krc, s.Lambda_range)
    assert j["hinf_norm"] == cert.hinf_norm and j["certificate"]["stable"] == cert.stable
    assert j["gamma"] == pytest.approx(
        gain_lmi_gamma(d.Am, aug.B, d.synthesis.Krc, s.Lambda_range, s)[0], rel=1e-6)
    assert j["paper"]["gamma"] == pytest.approx(
        gain_lmi_gamma(d.Am, aug.B, s.Krc_paper, s.Lambda_range, s)[0], rel=1e-6)
    # what the FMU is built from (racfmu build --design) and the bound for exactly that
    krc = s.Krc_paper if fmu_Krc == "paper" else d.synthesis.Krc
    f = j["fmu"]
    assert f["model_dir"] == str(model.path) and f["Krc_source"] == fmu_Krc
    np.testing.assert_allclose(f["Kx"], Kx, rtol=1e-8)
    assert f["Krc"] == krc.tolist()
    np.testing.assert_allclose(f["P"], P, rtol=1e-8, atol=1e-12)
    assert (f["P_source"], f["q_P"], f["Kx_source"]) == (P_source, 4.0, "lqr")
    assert f["Ap"] == model.plant.Ap.tolist() and f["Cp"] == model.plant.Cp.tolist()
    want = ultimate_bound(P, d.Am, aug.B, krc, s.Lambda_range, p.d0, lt, tt, s.sigma,
                          s.rho_lambda, s.rho_theta)
    assert j["ultimate_bound"]["fmu"]["valid"] == want["valid"]
    assert j["ultimate_bound"]["fmu"]["lambda_min_Q"] == pytest.approx(want["lambda_min_Q"])
    assert (j["model"], j["synthesis"]["w_u"], j["synthesis"]["max_pole_radius"]) == \
        (model.plant.name, s.w_u, s.max_pole_radius)
    nu16 = j["paper"]["theorem1_certificate"]["eq16_nu_max"]
    from racfmu.design import eq16_nu_max
    assert nu16 == eq16_nu_max(P, d.Am, aug.B, s.Krc_paper, s.eps)
    assert j["paper"]["eq19_gamma_with_adaptive_law_P"] == {
        f"Lambda={lam:g}": eq19_gamma(P, d.Am + lam * aug.B @ s.Krc_paper.reshape(1, -1), aug.B)
        for lam in s.Lambda_range}


@pytest.mark.parametrize("k1,nu", [(0.0, 0.2), (0.2, 0.12), (0.6, None)])
def test_eq16_nu_max_by_hand(k1, nu):
    """eq. 16/17 by hand on a 2x2 example: A_m = [[-1, 2], [0, -3]] (not symmetric),
    P = I, B = e1, eps = 0.5, K_rc = [k1, 0]: N = A_m^T + A_m + I + K_rc^T K_rc / eps =
    [[-1 + 2 k1^2, 2], [2, -5]]. k1 = 0: det 1, nu = 1 / [(-N)^-1]_11 = 1/5; k1 = 0.2:
    det 0.6, nu = 0.6 / 5; k1 = 0.6: det < 0, largest eigenvalue 0.45 (indefinite: None)."""
    from racfmu.design import eq16_nu_max

    Am = np.array([[-1.0, 2.0], [0.0, -3.0]])
    got = eq16_nu_max(np.eye(2), Am, np.array([[1.0], [0.0]]), np.array([k1, 0.0]), 0.5)
    assert got == (None if nu is None else pytest.approx(nu, rel=1e-12))


def test_parameter_error_bounds_ideal_closed_form(model):
    """eq. 28-31 inputs, "ideal": estimates start at 0, so the errors are the ideal
    parameters of eq. 9 at Lambda_min: ||lambda*|| = (1/Lambda_min - 1) ||K_x|| and
    ||theta*|| = ||theta_p|| / Lambda_min; an explicit pair is taken as given."""
    import dataclasses

    from racfmu.design import parameter_error_bounds

    s = dataclasses.replace(model.design, Lambda_range=(0.25, 0.5))
    Kx = np.array([3.0, 0.0, 4.0, 0.0])  # norm 5
    lt, tt = parameter_error_bounds(model.plant, Kx, s)
    assert lt == pytest.approx((1 / 0.25 - 1) * 5.0)
    assert tt == pytest.approx(np.linalg.norm(model.plant.theta_p) / 0.25)
    s2 = dataclasses.replace(s, parameter_error_bounds=(0.3, 0.7))
    assert parameter_error_bounds(model.plant, Kx, s2) == (0.3, 0.7)


def test_run_design_passes_the_solver_to_every_sdp(model, monkeypatch):
    """racfmu design --solver reaches each SDP of the design (synthesis, Theorem 1, the two
    eq. 20 bounds, run-time assurance's safe set); the SDPs are then solved by the configured
    solver to keep this fast (test_synthesis_with_scs_agrees solves one with SCS)."""
    import racfmu.design as design_mod
    import racfmu.design.hinf as hinf

    seen: list[tuple[str, str | None]] = []
    real = hinf._solve

    def spy(problem, settings, what, solver=None):
        seen.append((what, solver))
        return real(problem, settings, what, None)

    monkeypatch.setattr(hinf, "_solve", spy)
    design_mod.run_design(model, solver="SCS")
    assert [w for w, _ in seen] == ["robust H-inf synthesis of K_rc",
                                    "Theorem 1 (eq. 21) as printed",
                                    "eq. 20 bound for a given K_rc",
                                    "eq. 20 bound for a given K_rc",
                                    "the baseline's safe set (run-time assurance)"]
    assert all(solver == "SCS" for _, solver in seen), seen


def test_uncontrollable_model_names_the_pair(model):
    """eq. 4: B_p = 0 makes the augmented pair uncontrollable; the design says which pair."""
    import dataclasses

    from racfmu.design import run_design

    plant = dataclasses.replace(model.plant, Bp=np.zeros(3))
    with pytest.raises(UncontrollableError, match=r"augmented pair \(A, B\) of eq. 4"):
        run_design(dataclasses.replace(model, plant=plant))


def test_theorem1_as_printed_gamma_from_nu(model, design):
    """eq. 16-18 with sigma = 0.5, eps = 0.1 (not the paper's 1, 1): K_rc = 0 still, nu is
    unchanged (1/||(sI - A_m)^-1 B||inf^2), gamma^-2 = nu - eps sigma^2 = nu - 0.025 > 0
    and gamma = (gamma^-2)^-1/2; P is symmetric positive definite."""
    from racfmu.design import theorem1_as_printed

    B = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp).B
    t1 = theorem1_as_printed(design.Am, B, 0.5, 0.1, model.design)
    assert np.linalg.norm(t1.Krc) < 1e-6
    g_open, _ = hinf_norm(design.Am, B, np.eye(4))  # bounded real lemma, independently
    assert t1.nu == pytest.approx(1.0 / g_open**2, rel=1e-5)
    assert t1.gamma_inv_sq == pytest.approx(t1.nu - 0.1 * 0.25, rel=1e-12)
    assert t1.gamma == pytest.approx(t1.gamma_inv_sq ** -0.5, rel=1e-12)
    assert t1.P.shape == (4, 4) and np.min(np.linalg.eigvalsh(t1.P)) > 0
    assert t1.info["solver"] == model.design.solver


def test_the_shipped_pair_gets_a_certificate(model, design):
    """The paper's K_rc with the Lyapunov P has no ultimate bound (eq. 25's Q is
    indefinite at the ends of the Lambda range); the common P of eq. 20's LMI for that K_rc
    makes Q positive definite on the whole range: checked here by numpy's eigenvalues on a
    grid of Lambda (not only the vertices the LMI used), and then eq. 27/31 give alpha,
    beta."""
    from racfmu.design import augment, reference_matrix
    from racfmu.runtime.linear import closed_loop_matrix

    d = design.to_json()
    assert d["ultimate_bound"]["fmu"]["valid"] is False
    assert d["certified"]["shipped_pair_certified"] is False
    P = np.array(d["certified"]["P"])
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    Am = reference_matrix(aug, np.array(d["Kx"]))
    Krc = np.array(d["paper"]["Krc"])
    lo, hi = d["Lambda_range"]
    for lam in np.linspace(lo, hi, 11):
        Acl = closed_loop_matrix(Am, aug.B, Krc, lam)
        Q = -(Acl.T @ P + P @ Acl)
        assert np.linalg.eigvalsh(0.5 * (Q + Q.T)).min() > 0, lam
    ub = d["certified"]["ultimate_bound"]
    assert ub["valid"] and ub["alpha"] > 0 and ub["beta"] > 0
    # eq. 27 by hand: alpha = 2 lambda_max(P) d0 / lambda_min(Q) over the vertices
    qmin = min(np.linalg.eigvalsh(-(closed_loop_matrix(Am, aug.B, Krc, lam).T @ P
                                    + P @ closed_loop_matrix(Am, aug.B, Krc, lam))).min()
               for lam in (lo, hi))
    assert ub["alpha"] == pytest.approx(2 * np.linalg.eigvalsh(P).max() * model.plant.d0 / qmin,
                                        rel=1e-9)


@pytest.mark.slow
def test_krc_lmi_ships_the_certified_P(model, design):
    """With adaptive_law.P = "krc_lmi" the FMU's P is that P and the pair is certified;
    `racfmu design` says that the default pair is not and what krc_lmi gives."""
    import dataclasses
    import subprocess
    import sys

    from racfmu.design import run_design

    P = np.array(design.to_json()["certified"]["P"])
    cert = dataclasses.replace(model, design=dataclasses.replace(model.design,
                                                                 P_source="krc_lmi"))
    dc = run_design(cert).to_json()
    assert dc["ultimate_bound"]["fmu"]["valid"] and np.allclose(dc["fmu"]["P"], P, rtol=1e-6)
    assert dc["certified"]["shipped_pair_certified"] is True
    out = subprocess.run([sys.executable, "-m", "racfmu.cli", "design"], capture_output=True,
                         text=True, timeout=300).stdout
    assert "the shipped pair is NOT certified" in out and "'krc_lmi'" in out
    assert "L1 adaptive control (mode 4: designed here, not in the FMUs yet)" in out


# ------------------------------------------------------------------ L1: the filter condition
@pytest.mark.parametrize(("a", "w"), [(2.0, 30.0), (5.0, 0.7), (1.0, 1000.0)])
def test_l1_norm_against_the_closed_form(a, w):
    """G(s) = s / ((s + a)(s + w)), H = 1 / (s + a) through 1 - C(s) = s / (s + w): its
    impulse response (w e^{-w t} - a e^{-a t}) / (w - a) changes sign once, at
    t* = ln(w / a) / (w - a), and integrates to G(0) = 0, so ||G||_L1 =
    2 (e^{-a t*} - e^{-w t*}) / (w - a), written here from the formula, not the code."""
    from racfmu.design import l1

    A, B, C = l1.filtered_system(np.array([[-a]]), np.array([1.0]), w)
    ts = math.log(w / a) / (w - a)
    closed = 2.0 * (math.exp(-a * ts) - math.exp(-w * ts)) / (w - a)
    assert l1.l1_norm(A, B, C) == pytest.approx(closed, rel=1e-5)


def test_l1_lipschitz_bound_of_the_paper_term(model):
    """f = Lambda (theta_1 alpha^2 + theta_2 alpha^3) (eq. 34): |f'| <= Lambda_max (2 |theta_1|
    a + 3 |theta_2| a^2) on |alpha| <= a."""
    from racfmu.design import l1

    t1, t2 = (float(v) for v in model.plant.theta_p)
    a = 0.3
    want = 0.9 * (2 * abs(t1) * a + 3 * abs(t2) * a * a)
    assert l1.lipschitz_bound(model.plant.theta_p, model.plant.regressor, 0.9, a) == \
        pytest.approx(want, rel=1e-12)


def test_l1_smallest_bandwidth_is_where_the_condition_turns(model, design):
    """The design's smallest filter bandwidth: the condition holds there and fails 1 %
    below it, over the whole Lambda range (the smallest Lambda binds); with almost no
    bandwidth it fails (1 - C(s) -> 1 leaves H's static gain in G's slow tail)."""
    from racfmu.design import augment, l1, reference_matrix

    d = design.to_json()["l1"]
    aug = augment(model.plant.Ap, model.plant.Bp, model.plant.Cp)
    Am = reference_matrix(aug, np.array(design.Kx))
    lam = tuple(model.design.Lambda_range)
    w = d["min_bandwidth"]
    assert l1.l1_condition(Am, aug.B, w, d["lipschitz"], lam).holds
    assert not l1.l1_condition(Am, aug.B, 0.99 * w, d["lipschitz"], lam).holds
    assert not l1.l1_condition(Am, aug.B, 1e-3, d["lipschitz"], lam).holds
    assert d["condition_at"]["1"] > d["condition_at"]["10"] > d["condition_at"]["100"]


def test_lqr_gain_takes_a_full_weight_matrix():
    """eq. 7's LQR with a full (non-diagonal) state weight Q against scipy's Riccati solver
    written here: K = -R^-1 B^T P; a diagonal Q given as a vector is the same as its matrix."""
    import scipy.linalg as sla

    # (not a companion form with B = e_2: there x1 x2 = d(x1^2 / 2)/dt, and Q's cross term
    # adds a constant to the cost, leaving the gain as it is)
    A = np.array([[-1.0, 2.0], [0.5, -0.3]])
    B = np.array([[1.0], [0.3]])
    Q = np.array([[2.0, 0.5], [0.5, 1.0]])
    P = sla.solve_continuous_are(A, B, Q, np.array([[0.7]]))
    want = -(B.T @ P).ravel() / 0.7
    got = np.ravel(lqr_gain(A, B, Q, 0.7))
    assert np.allclose(got, want, rtol=1e-9) or np.allclose(got, -want, rtol=1e-9)
    assert np.allclose(np.ravel(lqr_gain(A, B, np.array([2.0, 1.0]), 0.7)),
                       np.ravel(lqr_gain(A, B, np.diag([2.0, 1.0]), 0.7)), rtol=1e-12)
    assert not np.allclose(np.ravel(lqr_gain(A, B, Q, 0.7)),
                           np.ravel(lqr_gain(A, B, np.diag(np.diag(Q)), 0.7)), rtol=1e-3)
