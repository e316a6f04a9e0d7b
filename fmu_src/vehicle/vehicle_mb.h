/* Multi-body vehicle model (29 states) after the CommonRoad MB model equations
 * (Althoff & Wuersching, "CommonRoad: Vehicle Models", 2020), with the PAC2002
 * combined-slip tyre and a per-wheel road friction factor.
 *
 * Written from the published equations; the Python package `commonroad-vehicle-models`
 * is used by our tests as the independent reference (see tests/test_vehicle_derivative.py).
 *
 * Two evaluation modes share one implementation:
 *  - VMB_MODE_REFERENCE reproduces the reference formulation exactly (hard switch to a
 *    kinematic model below |vx| = 0.1 m/s, unguarded slip denominators, S_vx inside the
 *    sine of the pure longitudinal formula, braking-positive slip in the combined-slip
 *    terms). Only used through the test entry point, to prove equation equivalence.
 *  - VMB_MODE_PLANT is what the FMU integrates: guarded slip denominators, tyre forces
 *    from wheel-frame slip velocities (so they vanish at standstill), vertical tyre forces
 *    clamped at zero (a lifted wheel carries no load), and three tyre corrections: S_vx added
 *    outside the sine; the driving-positive slip convention of PAC2002 in the combined-slip
 *    terms; the constant lateral shifts p_hy1, p_vy1, r_vy1 mirrored per vehicle side (left -, right +,
 *    the reference's signs at its static state) instead of switching with sign(camber), which
 *    flips 0.037 F_z per tyre whenever the camber crosses zero. With reference_tyre = 1 the
 *    plant mode keeps the reference's tyre formulas (used to compare integrations).
 */
#ifndef VEHICLE_MB_H
#define VEHICLE_MB_H

#define VMB_NX 29

/* State indices (0-based; CommonRoad's x1..x29 minus one). */
enum {
    VMB_X = 0, VMB_Y, VMB_DELTA, VMB_VX, VMB_PSI, VMB_R,
    VMB_ROLL, VMB_ROLL_RATE, VMB_PITCH, VMB_PITCH_RATE, VMB_VY, VMB_Z, VMB_VZ,
    VMB_ROLL_F, VMB_ROLL_RATE_F, VMB_VY_F, VMB_Z_F, VMB_VZ_F,
    VMB_ROLL_R, VMB_ROLL_RATE_R, VMB_VY_R, VMB_Z_R, VMB_VZ_R,
    VMB_OMEGA_LF, VMB_OMEGA_RF, VMB_OMEGA_LR, VMB_OMEGA_RR,
    VMB_DY_F, VMB_DY_R
};

/* Every parameter, in one list: the struct, the flat-array order of the test entry
 * point and the name list it reports are all generated from it. */
#define VMB_PARAM_LIST(X) \
    X(m) X(m_s) X(m_uf) X(m_ur) X(a) X(b) \
    X(I_Phi_s) X(I_y_s) X(I_z) X(I_xz_s) \
    X(K_sf) X(K_sdf) X(K_sr) X(K_sdr) \
    X(T_f) X(T_r) X(K_ras) X(K_tsf) X(K_tsr) X(K_rad) X(K_zt) \
    X(h_cg) X(h_raf) X(h_rar) X(h_s) \
    X(I_uf) X(I_ur) X(I_y_w) X(K_lt) X(R_w) X(T_sb) X(T_se) \
    X(D_f) X(D_r) X(E_f) X(E_r) \
    X(p_cx1) X(p_dx1) X(p_dx3) X(p_ex1) X(p_kx1) X(p_hx1) X(p_vx1) \
    X(r_bx1) X(r_bx2) X(r_cx1) X(r_ex1) X(r_hx1) \
    X(p_cy1) X(p_dy1) X(p_dy3) X(p_ey1) X(p_ky1) X(p_hy1) X(p_hy3) X(p_vy1) X(p_vy3) \
    X(r_by1) X(r_by2) X(r_by3) X(r_cy1) X(r_ey1) X(r_hy1) \
    X(r_vy1) X(r_vy3) X(r_vy4) X(r_vy5) X(r_vy6) \
    X(steer_min) X(steer_max) X(steer_rate_min) X(steer_rate_max) \
    X(a_max) X(v_switch) X(v_min) X(v_max)

#define VMB_DECLARE_FIELD(name) double name;
typedef struct {
    VMB_PARAM_LIST(VMB_DECLARE_FIELD)
} vmb_params;
#undef VMB_DECLARE_FIELD

typedef enum { VMB_MODE_REFERENCE = 0, VMB_MODE_PLANT = 1 } vmb_mode;

typedef struct {
    vmb_mode mode;
    double v_eps;        /* slip-denominator guard [m/s] (plant mode only) */
    int reference_tyre;  /* plant mode: 1 = the reference's tyre formulas (for comparisons) */
    double slip_control; /* plant mode: ABS / traction-control release slip at mu = 1 (0 = off) */
} vmb_options;

/* ABS and traction-control abstraction (plant mode, slip_control > 0): each wheel's brake
 * torque (drive torque) is scaled by clamp((s_hi - s) / band, 0, 1), s the braking (driving)
 * slip, s_hi = slip_control * mu (the tyre's peak slip scales with mu because its stiffness is
 * kept) and band = max(s_hi / 2, |T| R_w / (VMB_SLIP_CONTROL_RATE I_y_w u)): the band widens at
 * low speed so that the release gain never makes the wheel mode faster than
 * VMB_SLIP_CONTROL_RATE (RK4 at 1 ms stays stable). */
#define VMB_SLIP_CONTROL_RATE 1500.0

/* Per-wheel quantities, order LF, RF, LR, RR; filled by vmb_derivative when non-NULL. */
typedef struct {
    double F_z[4], F_x[4], F_y[4];  /* tyre forces in the wheel frame [N] */
    double slip[4];                 /* longitudinal slip, braking positive (1 - R w / u) [-] */
    double alpha[4];                /* slip angle [rad] */
    double sum_fx_body, sum_fy_body; /* tyre forces summed in the body frame [N] */
    double torque[4];               /* wheel torque applied (after ABS / traction control) [N m] */
} vmb_aux;

#define VMB_GRAVITY 9.81

/* Steering-rate and acceleration constraints of the reference (CommonRoad). */
double vmb_steering_constraint(const vmb_params *p, double delta, double steer_rate);
double vmb_acceleration_constraint(const vmb_params *p, double vx, double accel);

/* Right-hand side of the 29 MB states.
 *   steer_rate:   steering-angle rate after constraints [rad/s]
 *   wheel_torque: drive plus brake torque on each wheel (LF, RF, LR, RR) [N m]
 *   accel:        longitudinal acceleration input; used only by the reference mode's
 *                 kinematic branch (|vx| < 0.1 m/s)
 *   mu:           road friction factor under each wheel (1 = the tyre data's road)
 * Returns 0, or -1 if the result is not finite. */
int vmb_derivative(const vmb_params *p, const vmb_options *opt, const double x[VMB_NX],
                   double steer_rate, const double wheel_torque[4], double accel,
                   const double mu[4], double f[VMB_NX], vmb_aux *aux);

/* The reference model end to end: raw inputs u = (steering rate, acceleration), the
 * reference's input constraints and its acceleration-to-torque conversion, mu = 1. */
int vmb_reference_derivative(const vmb_params *p, const double x[VMB_NX], const double u[2],
                             double f[VMB_NX]);

#endif
