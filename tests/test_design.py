"""Offline design (paper sections 3.1-3.4): closed forms and cross-method checks."""

from __future__ import annotations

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
from racfmu.errors import ModelError, UncontrollableError
from racfmu.norms import hinf_norm, hinf_norm_sweep, sigma_max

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
    with pytest.raises(ModelError, match="not Hurwitz"):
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
    assert norm == pytest.approx(1 / (2 * zeta * np.sqrt(1 - zeta**2)), rel=1e-8)
    assert w == pytest.approx(wn * np.sqrt(1 - 2 * zeta**2), rel=1e-4)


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
    lemma), so with sigma = eps = 1 gamma^-2 = nu - eps sigma^2 < 0 (DESIGN.md section 6)."""
    t1 = design.theorem1
    assert np.linalg.norm(t1.Krc) < 1e-6
    B = np.array([[-0.0573], [0.0], [-3.5352], [0.0]])
    g_open, _ = hinf_norm(design.Am, B, np.eye(4))
    assert t1.nu == pytest.approx(1.0 / g_open**2, rel=1e-3)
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
