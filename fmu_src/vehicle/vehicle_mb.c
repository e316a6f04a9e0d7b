/* Multi-body vehicle model: see vehicle_mb.h. Equations from Althoff & Wuersching,
 * "CommonRoad: Vehicle Models" (2020), sections on the multi-body model and PAC2002. */
#include "vehicle_mb.h"

#include <math.h>
#include <stddef.h>

double vmb_steering_constraint(const vmb_params *p, double delta, double steer_rate)
{
    if ((delta <= p->steer_min && steer_rate <= 0.0) || (delta >= p->steer_max && steer_rate >= 0.0))
        return 0.0;
    if (steer_rate <= p->steer_rate_min) return p->steer_rate_min;
    if (steer_rate >= p->steer_rate_max) return p->steer_rate_max;
    return steer_rate;
}

double vmb_acceleration_constraint(const vmb_params *p, double vx, double accel)
{
    const double pos_limit = (vx > p->v_switch) ? p->a_max * p->v_switch / vx : p->a_max;
    if ((vx <= p->v_min && accel <= 0.0) || (vx >= p->v_max && accel >= 0.0)) return 0.0;
    if (accel <= -p->a_max) return -p->a_max;
    if (accel >= pos_limit) return pos_limit;
    return accel;
}

static double sign_of(double v) { return (v > 0.0) ? 1.0 : ((v < 0.0) ? -1.0 : 0.0); }

/* Magic-formula core: sin/cos(C atan(B s - E (B s - atan(B s)))) argument. */
static double mf_angle(double B, double C, double E, double s)
{
    const double bs = B * s;
    return C * atan(bs - E * (bs - atan(bs)));
}

/* Pure longitudinal force. slip: braking positive (1 - R w / u). mu: road factor on the peak
 * (p_dx1) and, as PAC2002's lambda_mu, on the vertical shift. shift_w in [0, 1] fades the
 * horizontal and vertical shifts out at standstill (plant mode; 1 in the reference mode).
 * B = K/(C D) is written with F_z cancelled so that a zero load gives zero force. */
static double tyre_fx_pure(const vmb_params *p, vmb_mode mode, double slip, double gamma,
                           double Fz, double mu, double shift_w)
{
    const double kappa = -slip; /* PAC2002 convention: driving positive */
    const double kappa_x = kappa + p->p_hx1 * shift_w;
    const double S_vx = Fz * p->p_vx1 * mu * shift_w;
    const double mu_x = mu * p->p_dx1 * (1.0 - p->p_dx3 * gamma * gamma);
    const double C_x = p->p_cx1;
    const double D_x = mu_x * Fz;
    const double B_x = p->p_kx1 / (C_x * mu_x);
    const double ang = mf_angle(B_x, C_x, p->p_ex1, kappa_x);
    if (mode == VMB_MODE_REFERENCE)
        return D_x * sin(ang + S_vx); /* the reference adds S_vx inside the sine */
    return D_x * sin(ang) + S_vx;
}

/* Pure lateral force; also returns the lateral friction coefficient mu_y. side: 0 = the
 * reference's sign(gamma) form of the constant shifts, -1 / +1 = mirrored for left / right
 * tyres. mu and shift_w as for tyre_fx_pure. */
static double tyre_fy_pure(const vmb_params *p, double alpha, double gamma, double Fz,
                           double mu, double shift_w, double side, double *mu_y_out)
{
    const double sg = (side == 0.0) ? sign_of(gamma) : side;
    const double S_hy = (sg * p->p_hy1 + p->p_hy3 * gamma) * shift_w;
    const double S_vy = Fz * (sg * p->p_vy1 + p->p_vy3 * gamma) * mu * shift_w;
    const double alpha_y = alpha + S_hy;
    const double mu_y = mu * p->p_dy1 * (1.0 - p->p_dy3 * gamma * gamma);
    const double C_y = p->p_cy1;
    const double D_y = mu_y * Fz;
    const double B_y = p->p_ky1 / (C_y * mu_y);
    *mu_y_out = mu_y;
    return D_y * sin(mf_angle(B_y, C_y, p->p_ey1, alpha_y)) + S_vy;
}

/* Combined slip, longitudinal: weighting of the pure force by the slip angle. */
static double tyre_fx_comb(const vmb_params *p, double kappa, double alpha, double F0x)
{
    const double S_h = p->r_hx1;
    const double alpha_s = alpha + S_h;
    const double B = p->r_bx1 / sqrt(1.0 + (p->r_bx2 * kappa) * (p->r_bx2 * kappa)); /* r_bx1 cos(atan(r_bx2 k)) */
    const double C = p->r_cx1;
    const double E = p->r_ex1;
    const double D = F0x / cos(mf_angle(B, C, E, S_h));
    return D * cos(mf_angle(B, C, E, alpha_s));
}

/* Combined slip, lateral: weighting by the longitudinal slip plus the slip-induced S_vy.
 * side: 0 = the reference (r_vy1 as given on every tyre), -1 / +1 = r_vy1 mirrored for left /
 * right tyres like p_vy1, so that braking straight induces no net side force. */
static double tyre_fy_comb(const vmb_params *p, double kappa, double alpha, double gamma,
                           double mu_y, double Fz, double F0y, double side)
{
    const double S_h = p->r_hy1;
    const double kappa_s = kappa + S_h;
    const double ba = p->r_by2 * (alpha - p->r_by3);
    const double B = p->r_by1 / sqrt(1.0 + ba * ba); /* r_by1 cos(atan(r_by2 (alpha - r_by3))) */
    const double C = p->r_cy1;
    const double E = p->r_ey1;
    const double D = F0y / cos(mf_angle(B, C, E, S_h));
    const double va = p->r_vy4 * alpha;
    const double r_vy1 = (side == 0.0) ? p->r_vy1 : side * p->r_vy1;
    const double D_vy = mu_y * Fz * (r_vy1 + p->r_vy3 * gamma) / sqrt(1.0 + va * va);
    const double S_vy = D_vy * sin(p->r_vy5 * atan(p->r_vy6 * kappa));
    return D * cos(mf_angle(B, C, E, kappa_s)) + S_vy;
}

int vmb_derivative(const vmb_params *p, const vmb_options *opt, const double x[VMB_NX],
                   double steer_rate, const double wheel_torque[4], double accel,
                   const double mu[4], double f[VMB_NX], vmb_aux *aux)
{
    const double g = VMB_GRAVITY;
    const int ref = (opt->mode == VMB_MODE_REFERENCE);
    const int ref_tyre = ref || opt->reference_tyre;
    const vmb_mode tyre_mode = ref_tyre ? VMB_MODE_REFERENCE : VMB_MODE_PLANT;
    const double v_eps = opt->v_eps;
    const double delta = x[VMB_DELTA], vx = x[VMB_VX], r = x[VMB_R], vy = x[VMB_VY];
    const double phi = x[VMB_ROLL], phi_f = x[VMB_ROLL_F], phi_r = x[VMB_ROLL_R];
    const double z = x[VMB_Z], z_f = x[VMB_Z_F], z_r = x[VMB_Z_R];
    const double cd = cos(delta), sd = sin(delta);
    const double cphi = cos(phi), sphi = sin(phi);
    const double cphi_f = cos(phi_f), sphi_f = sin(phi_f);
    const double cphi_r = cos(phi_r), sphi_r = sin(phi_r);
    const int kinematic = ref && fabs(vx) < 0.1;
    double Fz[4], uw[4], slip[4], alpha[4], zS[4], dzS[4], gam[4], shift_w[4];
    double Fx[4], Fy[4];
    int i;

    /* vertical tyre forces from the tyre springs */
    Fz[0] = (z_f + p->R_w * (cphi_f - 1.0) - 0.5 * p->T_f * sphi_f) * p->K_zt;
    Fz[1] = (z_f + p->R_w * (cphi_f - 1.0) + 0.5 * p->T_f * sphi_f) * p->K_zt;
    Fz[2] = (z_r + p->R_w * (cphi_r - 1.0) - 0.5 * p->T_r * sphi_r) * p->K_zt;
    Fz[3] = (z_r + p->R_w * (cphi_r - 1.0) + 0.5 * p->T_r * sphi_r) * p->K_zt;
    if (!ref)
        for (i = 0; i < 4; i++) if (Fz[i] < 0.0) Fz[i] = 0.0; /* a lifted tyre pulls nothing */

    /* wheel-centre velocities: along x of the body (u_c) and lateral (v_c), wheel frame (uw) */
    {
        const double uc[4] = {vx + 0.5 * p->T_f * r, vx - 0.5 * p->T_f * r,
                              vx + 0.5 * p->T_r * r, vx - 0.5 * p->T_r * r};
        const double vc_f = vy + p->a * r - x[VMB_ROLL_RATE_F] * (p->R_w - z_f);
        const double vc_r = vy - p->b * r - x[VMB_ROLL_RATE_R] * (p->R_w - z_r);
        const double vc[4] = {vc_f, vc_f, vc_r, vc_r};
        const double vw_f = vy + p->a * r; /* the reference's wheel speed omits the roll-rate term */
        uw[0] = uc[0] * cd + vw_f * sd;
        uw[1] = uc[1] * cd + vw_f * sd;
        uw[2] = uc[2];
        uw[3] = uc[3];
        for (i = 0; i < 4; i++) {
            const double omega = x[VMB_OMEGA_LF + i];
            shift_w[i] = 1.0;
            if (ref) {
                if (uw[i] < 0.0) uw[i] = 0.0;
                slip[i] = kinematic ? 0.0 : 1.0 - p->R_w * omega / uw[i];
                if (kinematic) alpha[i] = 0.0;
                else alpha[i] = atan(vc[i] / uc[i]) - ((i < 2) ? delta : 0.0);
            } else {
                /* guarded denominators: below v_eps the tyre acts as a stiff damper on
                 * the slip velocities, which vanish at standstill */
                const double om = (omega > 0.0) ? omega : 0.0;
                const double den_s = (fabs(uw[i]) > v_eps) ? fabs(uw[i]) : v_eps;
                double vsx, vsy, den_a;
                slip[i] = (uw[i] - p->R_w * om) / den_s;
                if (i < 2) { vsx = uc[i] * cd + vc[i] * sd; vsy = vc[i] * cd - uc[i] * sd; }
                else { vsx = uc[i]; vsy = vc[i]; }
                den_a = (fabs(vsx) > v_eps) ? fabs(vsx) : v_eps;
                alpha[i] = atan(vsy / den_a);
                {
                    const double speed = sqrt(vsx * vsx + vsy * vsy);
                    shift_w[i] = (speed < v_eps) ? speed / v_eps : 1.0;
                }
            }
        }
    }

    /* suspension deflections and camber */
    {
        const double hz_f = p->h_s - p->R_w + z_f - z, hz_r = p->h_s - p->R_w + z_r - z;
        const double base_f = hz_f / cphi - p->h_s + p->R_w + p->a * x[VMB_PITCH];
        const double base_r = hz_r / cphi - p->h_s + p->R_w - p->b * x[VMB_PITCH];
        const double dbase_f = x[VMB_VZ_F] - x[VMB_VZ] + p->a * x[VMB_PITCH_RATE];
        const double dbase_r = x[VMB_VZ_R] - x[VMB_VZ] - p->b * x[VMB_PITCH_RATE];
        zS[0] = base_f + 0.5 * (phi - phi_f) * p->T_f;
        zS[1] = base_f - 0.5 * (phi - phi_f) * p->T_f;
        zS[2] = base_r + 0.5 * (phi - phi_r) * p->T_r;
        zS[3] = base_r - 0.5 * (phi - phi_r) * p->T_r;
        dzS[0] = dbase_f + 0.5 * (x[VMB_ROLL_RATE] - x[VMB_ROLL_RATE_F]) * p->T_f;
        dzS[1] = dbase_f - 0.5 * (x[VMB_ROLL_RATE] - x[VMB_ROLL_RATE_F]) * p->T_f;
        dzS[2] = dbase_r + 0.5 * (x[VMB_ROLL_RATE] - x[VMB_ROLL_RATE_R]) * p->T_r;
        dzS[3] = dbase_r - 0.5 * (x[VMB_ROLL_RATE] - x[VMB_ROLL_RATE_R]) * p->T_r;
        gam[0] = phi + p->D_f * zS[0] + p->E_f * zS[0] * zS[0];
        gam[1] = phi - p->D_f * zS[1] - p->E_f * zS[1] * zS[1];
        gam[2] = phi + p->D_r * zS[2] + p->E_r * zS[2] * zS[2];
        gam[3] = phi - p->D_r * zS[3] - p->E_r * zS[3] * zS[3];
    }

    /* tyre forces: pure slip, then combined-slip weighting */
    for (i = 0; i < 4; i++) {
        /* the reference feeds braking-positive slip to the combined terms; PAC2002 uses
         * driving-positive slip there as in the pure formula */
        const double kappa_comb = ref_tyre ? slip[i] : -slip[i];
        const double side = ref_tyre ? 0.0 : ((i == 0 || i == 2) ? -1.0 : 1.0);
        double mu_y;
        const double F0x = tyre_fx_pure(p, tyre_mode, slip[i], gam[i], Fz[i], mu[i], shift_w[i]);
        const double F0y = tyre_fy_pure(p, alpha[i], gam[i], Fz[i], mu[i], shift_w[i], side, &mu_y);
        if (!ref && Fz[i] <= 0.0) { Fx[i] = 0.0; Fy[i] = 0.0; continue; }
        Fx[i] = tyre_fx_comb(p, kappa_comb, alpha[i], F0x);
        Fy[i] = tyre_fy_comb(p, kappa_comb, alpha[i], gam[i], mu_y, Fz[i], F0y, side);
    }

    {
        /* compliant joints between sprung and unsprung masses */
        const double dz_f = p->h_s - p->R_w + z_f - z, dz_r = p->h_s - p->R_w + z_r - z;
        const double dphi_f = phi - phi_f, dphi_r = phi - phi_r;
        const double ddphi_f = x[VMB_ROLL_RATE] - x[VMB_ROLL_RATE_F];
        const double ddphi_r = x[VMB_ROLL_RATE] - x[VMB_ROLL_RATE_R];
        const double ddz_f = x[VMB_VZ_F] - x[VMB_VZ], ddz_r = x[VMB_VZ_R] - x[VMB_VZ];
        const double ddy_f = vy + p->a * r - x[VMB_VY_F];
        const double ddy_r = vy - p->b * r - x[VMB_VY_R];
        const double del_f = dz_f * sphi - x[VMB_DY_F] * cphi - (p->h_raf - p->R_w) * sin(dphi_f);
        const double del_r = dz_r * sphi - x[VMB_DY_R] * cphi - (p->h_rar - p->R_w) * sin(dphi_r);
        const double ddel_f = (dz_f * cphi + x[VMB_DY_F] * sphi) * x[VMB_ROLL_RATE] + ddz_f * sphi
                              - ddy_f * cphi - (p->h_raf - p->R_w) * cos(dphi_f) * ddphi_f;
        const double ddel_r = (dz_r * cphi + x[VMB_DY_R] * sphi) * x[VMB_ROLL_RATE] + ddz_r * sphi
                              - ddy_r * cphi - (p->h_rar - p->R_w) * cos(dphi_r) * ddphi_r;
        const double F_RAF = del_f * p->K_ras + ddel_f * p->K_rad;
        const double F_RAR = del_r * p->K_ras + ddel_r * p->K_rad;

        /* suspension forces (bump stops, squat and lift neglected as in the reference) */
        const double st_f = p->m_s * g * p->b / (2.0 * (p->a + p->b));
        const double st_r = p->m_s * g * p->a / (2.0 * (p->a + p->b));
        const double F_SLF = st_f - zS[0] * p->K_sf - dzS[0] * p->K_sdf + dphi_f * p->K_tsf / p->T_f;
        const double F_SRF = st_f - zS[1] * p->K_sf - dzS[1] * p->K_sdf - dphi_f * p->K_tsf / p->T_f;
        const double F_SLR = st_r - zS[2] * p->K_sr - dzS[2] * p->K_sdr + dphi_r * p->K_tsr / p->T_r;
        const double F_SRR = st_r - zS[3] * p->K_sr - dzS[3] * p->K_sdr - dphi_r * p->K_tsr / p->T_r;

        const double Fxf = Fx[0] + Fx[1], Fyf = Fy[0] + Fy[1];
        const double Fxr = Fx[2] + Fx[3], Fyr = Fy[2] + Fy[3];
        const double sumX = Fxr + Fxf * cd - Fyf * sd;
        const double sumN = Fyf * p->a * cd + Fxf * p->a * sd + (Fy[1] - Fy[0]) * 0.5 * p->T_f * sd
                            + (Fx[0] - Fx[1]) * 0.5 * p->T_f * cd + (Fx[2] - Fx[3]) * 0.5 * p->T_r
                            - Fyr * p->b;
        const double sumFS = F_SLF + F_SLR + F_SRF + F_SRR;
        const double sumY_s = (F_RAF + F_RAR) * cphi + sumFS * sphi;
        const double sumL = 0.5 * F_SLF * p->T_f + 0.5 * F_SLR * p->T_r - 0.5 * F_SRF * p->T_f
                            - 0.5 * F_SRR * p->T_r
                            - F_RAF / cphi * (p->h_s - z - p->R_w + z_f - (p->h_raf - p->R_w) * cphi_f)
                            - F_RAR / cphi * (p->h_s - z - p->R_w + z_r - (p->h_rar - p->R_w) * cphi_r);
        const double sumZ_s = sumFS * cphi - (F_RAF + F_RAR) * sphi;
        const double sumM_s = p->a * (F_SLF + F_SRF) - p->b * (F_SLR + F_SRR)
                              + (Fxf * cd - Fyf * sd + Fxr) * (p->h_s - z);
        const double Fyf_body = Fyf * cd + Fxf * sd;
        const double sumL_uf = 0.5 * F_SRF * p->T_f - 0.5 * F_SLF * p->T_f - F_RAF * (p->h_raf - p->R_w)
                               + Fz[0] * (p->R_w * sphi_f + 0.5 * p->T_f * cphi_f - p->K_lt * Fy[0])
                               - Fz[1] * (-p->R_w * sphi_f + 0.5 * p->T_f * cphi_f + p->K_lt * Fy[1])
                               - Fyf_body * (p->R_w - z_f);
        const double sumL_ur = 0.5 * F_SRR * p->T_r - 0.5 * F_SLR * p->T_r - F_RAR * (p->h_rar - p->R_w)
                               + Fz[2] * (p->R_w * sphi_r + 0.5 * p->T_r * cphi_r - p->K_lt * Fy[2])
                               - Fz[3] * (-p->R_w * sphi_r + 0.5 * p->T_r * cphi_r + p->K_lt * Fy[3])
                               - Fyr * (p->R_w - z_r);
        const double sumZ_uf = Fz[0] + Fz[1] + F_RAF * sphi - (F_SLF + F_SRF) * cphi;
        const double sumZ_ur = Fz[2] + Fz[3] + F_RAR * sphi - (F_SLR + F_SRR) * cphi;
        const double sumY_uf = Fyf_body - F_RAF * cphi - (F_SLF + F_SRF) * sphi;
        const double sumY_ur = Fyr - F_RAR * cphi - (F_SLR + F_SRR) * sphi;
        const double Iz_eff = p->I_z - p->I_xz_s * p->I_xz_s / p->I_Phi_s;
        const double Iphi_eff = p->I_Phi_s - p->I_xz_s * p->I_xz_s / p->I_z;

        if (kinematic) {
            /* reference: kinematic single-track model about the centre of mass */
            const double lwb = p->a + p->b;
            const double td = tan(delta);
            const double beta = atan(td * p->b / lwb);
            const double tb = td * td * p->b / lwb;
            const double d_beta = (p->b * steer_rate) / (lwb * cd * cd * (1.0 + tb * tb));
            f[VMB_X] = vx * cos(beta + x[VMB_PSI]);
            f[VMB_Y] = vx * sin(beta + x[VMB_PSI]);
            f[VMB_DELTA] = steer_rate;
            f[VMB_VX] = accel;
            f[VMB_PSI] = vx * cos(beta) * td / lwb;
            f[VMB_R] = 1.0 / lwb * (accel * cphi * td - vx * sphi * d_beta * td
                                    + vx * cphi * steer_rate / (cd * cd));
        } else {
            if (ref) {
                const double beta = atan(vy / vx);
                const double vel = sqrt(vx * vx + vy * vy);
                f[VMB_X] = cos(beta + x[VMB_PSI]) * vel;
                f[VMB_Y] = sin(beta + x[VMB_PSI]) * vel;
            } else {
                const double cp = cos(x[VMB_PSI]), sp = sin(x[VMB_PSI]);
                f[VMB_X] = vx * cp - vy * sp;
                f[VMB_Y] = vx * sp + vy * cp;
            }
            f[VMB_DELTA] = steer_rate;
            f[VMB_VX] = sumX / p->m + r * vy;
            f[VMB_PSI] = r;
            f[VMB_R] = (sumN + p->I_xz_s / p->I_Phi_s * sumL) / Iz_eff;
        }
        f[VMB_ROLL] = x[VMB_ROLL_RATE];
        f[VMB_ROLL_RATE] = (p->I_xz_s / p->I_z * sumN + sumL) / Iphi_eff;
        f[VMB_PITCH] = x[VMB_PITCH_RATE];
        f[VMB_PITCH_RATE] = sumM_s / p->I_y_s;
        f[VMB_VY] = sumY_s / p->m_s - r * vx;
        f[VMB_Z] = x[VMB_VZ];
        f[VMB_VZ] = g - sumZ_s / p->m_s;

        f[VMB_ROLL_F] = x[VMB_ROLL_RATE_F];
        f[VMB_ROLL_RATE_F] = sumL_uf / p->I_uf;
        f[VMB_VY_F] = sumY_uf / p->m_uf - r * vx;
        f[VMB_Z_F] = x[VMB_VZ_F];
        f[VMB_VZ_F] = g - sumZ_uf / p->m_uf;

        f[VMB_ROLL_R] = x[VMB_ROLL_RATE_R];
        f[VMB_ROLL_RATE_R] = sumL_ur / p->I_ur;
        f[VMB_VY_R] = sumY_ur / p->m_ur - r * vx;
        f[VMB_Z_R] = x[VMB_VZ_R];
        f[VMB_VZ_R] = g - sumZ_ur / p->m_ur;

        for (i = 0; i < 4; i++) {
            double torque = wheel_torque[i];
            if (!ref && opt->slip_control > 0.0 && torque != 0.0) {
                /* ABS on brake torque (braking slip > 0), traction control on drive torque
                 * (driving slip < 0): the same release law on the slip in the torque's sense */
                const double s_hi = opt->slip_control * mu[i];
                const double s_dir = (torque < 0.0) ? slip[i] : -slip[i];
                const double den = (fabs(uw[i]) > v_eps) ? fabs(uw[i]) : v_eps;
                double band = 0.5 * s_hi;
                const double band_rate = fabs(torque) * p->R_w / (VMB_SLIP_CONTROL_RATE * p->I_y_w * den);
                double gain;
                if (band_rate > band) band = band_rate;
                gain = (s_hi - s_dir) / band;
                torque *= (gain < 0.0) ? 0.0 : ((gain > 1.0) ? 1.0 : gain);
            }
            if (aux != NULL) aux->torque[i] = torque;
            {
            double dw = (-p->R_w * Fx[i] + torque) / p->I_y_w;
            /* negative wheel spin forbidden */
            if (ref) { if (x[VMB_OMEGA_LF + i] < 0.0) dw = 0.0; }
            else if (x[VMB_OMEGA_LF + i] <= 0.0 && dw < 0.0) dw = 0.0;
            f[VMB_OMEGA_LF + i] = dw;
            }
        }
        f[VMB_DY_F] = ddy_f;
        f[VMB_DY_R] = ddy_r;

        if (aux != NULL) {
            for (i = 0; i < 4; i++) {
                aux->F_z[i] = Fz[i]; aux->F_x[i] = Fx[i]; aux->F_y[i] = Fy[i];
                aux->slip[i] = slip[i]; aux->alpha[i] = alpha[i];
            }
            aux->sum_fx_body = sumX;
            aux->sum_fy_body = Fyf_body + Fyr;
        }
    }
    for (i = 0; i < VMB_NX; i++)
        if (!isfinite(f[i])) return -1;
    return 0;
}

int vmb_reference_derivative(const vmb_params *p, const double x[VMB_NX], const double u[2],
                             double f[VMB_NX])
{
    const vmb_options opt = {VMB_MODE_REFERENCE, 0.0, 1, 0.0};
    const double mu[4] = {1.0, 1.0, 1.0, 1.0};
    const double steer_rate = vmb_steering_constraint(p, x[VMB_DELTA], u[0]);
    const double accel = vmb_acceleration_constraint(p, x[VMB_VX], u[1]);
    /* the reference turns acceleration into engine or brake torque: T = m R_w a */
    const double T_E = (accel > 0.0) ? p->m * p->R_w * accel : 0.0;
    const double T_B = (accel > 0.0) ? 0.0 : p->m * p->R_w * accel;
    double torque[4];
    torque[0] = torque[1] = 0.5 * p->T_sb * T_B + 0.5 * p->T_se * T_E;
    torque[2] = torque[3] = 0.5 * (1.0 - p->T_sb) * T_B + 0.5 * (1.0 - p->T_se) * T_E;
    return vmb_derivative(p, &opt, x, steer_rate, torque, accel, mu, f, NULL);
}
