/* Vehicle model callbacks for the shared FMI layer: the multi-body model (vehicle_mb.c, plant
 * mode) driven by a steering actuator and a speed controller, with per-wheel road friction
 * looked up from friction zones along the track (vehicle_track.c). docs/vehicle.md. */
#include <math.h>
#include <string.h>

#include "fmu_model.h"
#include "vehicle_mb.h"
#include "vehicle_track.h"

#define VEH_MAX_ZONES 24
#define VEH_MAX_SEGMENTS 32

/* The MB state block occupies x[0..28] in the MB model's order (a compile-time check: the
 * array size is negative if model.toml's [[state]] order differs). */
#define VEH_SAME(a, b) ((int)(a) == (int)(b))
typedef char vehicle_state_order_matches_mb[(VEH_SAME(STATE_x, VMB_X) && VEH_SAME(STATE_steer, VMB_DELTA) &&
                                             VEH_SAME(STATE_vx, VMB_VX) && VEH_SAME(STATE_vy, VMB_VY) &&
                                             VEH_SAME(STATE_omega_lf, VMB_OMEGA_LF) && VEH_SAME(STATE_dy_r, VMB_DY_R) &&
                                             VEH_SAME(STATE_speed_error_integral, VMB_NX))
                                                ? 1 : -1];
#undef VEH_SAME

static void mb_params(const ModelVariables *v, vmb_params *p)
{
#define VEH_COPY(name) p->name = v->name;
    VMB_PARAM_LIST(VEH_COPY)
#undef VEH_COPY
}

static vtrack track_of(const ModelVariables *v)
{
    vtrack t;
    t.n = v->track_segment_count;
    t.len = v->track_length;
    t.curv = v->track_curvature;
    t.x = v->trk_x; t.y = v->trk_y; t.psi = v->trk_psi; t.s = v->trk_s;
    t.cpsi = v->trk_cos; t.spsi = v->trk_sin;
    t.total = v->trk_total;
    return t;
}

static vzones zones_of(const ModelVariables *v)
{
    vzones z;
    z.n = v->zone_count;
    z.s0 = v->zone_s_start; z.s1 = v->zone_s_end; z.mu = v->zone_mu;
    z.mu_default = v->mu_default;
    z.blend = v->zone_blend;
    z.total = v->trk_total;
    return z;
}

/* Road friction under each tyre's contact point (wheel centre projected on the ground). */
static void wheel_friction(const ModelVariables *v, const double x[], double mu[4])
{
    int i;
    if (v->track_segment_count <= 0 || v->zone_count <= 0) {
        for (i = 0; i < 4; i++) mu[i] = v->mu_default;
        return;
    }
    {
        const vtrack t = track_of(v);
        const vzones z = zones_of(v);
        const double c = cos(x[STATE_yaw]), s = sin(x[STATE_yaw]);
        const double lx[4] = {v->a, v->a, -v->b, -v->b};
        const double ly[4] = {0.5 * v->T_f, -0.5 * v->T_f, 0.5 * v->T_r, -0.5 * v->T_r};
        int seg = -1;
        for (i = 0; i < 4; i++) {
            const double px = x[STATE_x] + c * lx[i] - s * ly[i];
            const double py = x[STATE_y] + s * lx[i] + c * ly[i];
            double sw, dw;
            seg = vtrack_project(&t, px, py, seg, &sw, &dw); /* previous wheel's segment first */
            mu[i] = vzones_mu(&z, sw);
        }
    }
}

typedef struct {
    double steer_rate, accel, drive, brake, dint;
    double torque[4];
} actuation;

/* Steering actuator and low-level speed controller (PI on speed, anti-windup, drive torque
 * limited by torque and power, brake by a deceleration limit). */
static void actuate(const ModelVariables *v, const vmb_params *p, const double x[], actuation *a)
{
    const double vx = x[STATE_vx];
    double target = v->steer_cmd, err, a_pi, a_hi, a_lo, t_lim, total;
    if (target < p->steer_min) target = p->steer_min;
    if (target > p->steer_max) target = p->steer_max;
    a->steer_rate = vmb_steering_constraint(p, x[STATE_steer], (target - x[STATE_steer]) / v->steer_tau);

    err = v->speed_cmd - vx;
    a_pi = v->speed_kp * err + v->speed_ki * x[STATE_speed_error_integral];
    {
        /* power limit at the driven wheels' speed (drive-split weighted), as an engine through a
         * gearbox: bounds the torque on a spinning wheel; equals P R_w / vx when rolling */
        const double w_f = 0.5 * (x[STATE_omega_lf] + x[STATE_omega_rf]);
        const double w_r = 0.5 * (x[STATE_omega_lr] + x[STATE_omega_rr]);
        const double w_drive = p->T_se * w_f + (1.0 - p->T_se) * w_r;
        const double w_min = 1.0 / p->R_w;
        t_lim = v->drive_power_max / (w_drive > w_min ? w_drive : w_min);
    }
    if (t_lim > v->drive_torque_max) t_lim = v->drive_torque_max;
    a_hi = t_lim / (p->m * p->R_w);
    a_lo = -v->brake_decel_max;
    a->dint = err;
    if (a_pi > a_hi) { a->accel = a_hi; if (err > 0.0) a->dint = 0.0; }
    else if (a_pi < a_lo) { a->accel = a_lo; if (err < 0.0) a->dint = 0.0; }
    else a->accel = a_pi;

    total = p->m * p->R_w * a->accel;
    if (total > 0.0) {
        a->drive = total; a->brake = 0.0;
        a->torque[0] = a->torque[1] = 0.5 * p->T_se * total;
        a->torque[2] = a->torque[3] = 0.5 * (1.0 - p->T_se) * total;
    } else {
        a->drive = 0.0; a->brake = -total;
        a->torque[0] = a->torque[1] = 0.5 * p->T_sb * total;
        a->torque[2] = a->torque[3] = 0.5 * (1.0 - p->T_sb) * total;
    }
}

static int evaluate(const ModelVariables *v, const double x[], double dx[], actuation *act, double mu[4],
                    vmb_aux *aux)
{
    vmb_params p;
    vmb_options opt;
    mb_params(v, &p);
    opt.mode = VMB_MODE_PLANT;
    opt.v_eps = v->v_eps;
    opt.reference_tyre = v->reference_tyre ? 1 : 0;
    opt.slip_control = v->slip_control;
    wheel_friction(v, x, mu);
    actuate(v, &p, x, act);
    dx[STATE_speed_error_integral] = act->dint;
    return vmb_derivative(&p, &opt, x, act->steer_rate, act->torque, act->accel, mu, dx, aux);
}

/* ---- initialization: cross-parameter checks and the initial state ---------------------------- */

static FmuStatus check_unused(const FmuInstance *inst, const char *name, const double *arr, int used,
                              int cap, double unused_value, const char *count_name)
{
    int k;
    for (k = used; k < cap; k++)
        if (arr[k] != unused_value) {
            fmu_log(inst, FMU_ERROR,
                    "%s[%d] = %g is set beyond %s = %d: %s must hold exactly %s entries (mismatched array length)",
                    name, k + 1, arr[k], count_name, used, name, count_name);
            return FMU_ERROR;
        }
    return FMU_OK;
}

static FmuStatus check_track_and_zones(const FmuInstance *inst, ModelVariables *v)
{
    const int ns = v->track_segment_count, nz = v->zone_count;
    int k;
    if (ns < 0 || ns > VEH_MAX_SEGMENTS) {
        fmu_log(inst, FMU_ERROR, "track_segment_count = %d must be in 0..%d", ns, VEH_MAX_SEGMENTS);
        return FMU_ERROR;
    }
    if (nz < 0 || nz > VEH_MAX_ZONES) {
        fmu_log(inst, FMU_ERROR, "zone_count = %d must be in 0..%d", nz, VEH_MAX_ZONES);
        return FMU_ERROR;
    }
    if (check_unused(inst, "track_length", v->track_length, ns, VEH_MAX_SEGMENTS, 0.0, "track_segment_count") ||
        check_unused(inst, "track_curvature", v->track_curvature, ns, VEH_MAX_SEGMENTS, 0.0, "track_segment_count") ||
        check_unused(inst, "zone_s_start", v->zone_s_start, nz, VEH_MAX_ZONES, -1.0, "zone_count") ||
        check_unused(inst, "zone_s_end", v->zone_s_end, nz, VEH_MAX_ZONES, -1.0, "zone_count") ||
        check_unused(inst, "zone_mu", v->zone_mu, nz, VEH_MAX_ZONES, 0.0, "zone_count"))
        return FMU_ERROR;
    for (k = 0; k < ns; k++)
        if (!(v->track_length[k] > 0.0) || !isfinite(v->track_curvature[k])) {
            fmu_log(inst, FMU_ERROR, "track segment %d: track_length = %g must be > 0 and track_curvature = %g finite",
                    k + 1, v->track_length[k], v->track_curvature[k]);
            return FMU_ERROR;
        }
    v->trk_total = 0.0;
    if (ns > 0) {
        double heading_gap;
        const double gap = vtrack_prepare(ns, v->track_length, v->track_curvature, v->track_x0, v->track_y0,
                                          v->track_psi0, v->trk_x, v->trk_y, v->trk_psi, v->trk_s, v->trk_cos,
                                          v->trk_sin, &v->trk_total, &heading_gap);
        if (gap > 0.05 || fabs(heading_gap) > 1e-3) {
            fmu_log(inst, FMU_ERROR,
                    "track is not closed: the last segment ends %.4g m and %.4g rad away from the start pose",
                    gap, heading_gap);
            return FMU_ERROR;
        }
    }
    if (nz > 0) {
        const vzones z = zones_of(v);
        int bad;
        const char *msg;
        if (ns == 0) {
            fmu_log(inst, FMU_ERROR, "zone_count = %d needs a track (track_segment_count > 0): zones are placed by arc length", nz);
            return FMU_ERROR;
        }
        for (k = 0; k < nz; k++)
            if (v->zone_mu[k] <= 0.0 && v->zone_s_start[k] == -1.0 && v->zone_s_end[k] == -1.0) {
                fmu_log(inst, FMU_ERROR,
                        "zone %d of zone_count = %d is not set: zone_s_start, zone_s_end and zone_mu must each hold exactly zone_count entries (mismatched array length)",
                        k + 1, nz);
                return FMU_ERROR;
            }
        msg = vzones_check(&z, &bad);
        if (msg != NULL) {
            if (bad >= 0)
                fmu_log(inst, FMU_ERROR, "friction zone %d (zone_s_start = %g, zone_s_end = %g, zone_mu = %g, track length %g m): %s",
                        bad + 1, v->zone_s_start[bad], v->zone_s_end[bad], v->zone_mu[bad], v->trk_total, msg);
            else
                fmu_log(inst, FMU_ERROR, "friction zones: %s (mu_default = %g, zone_blend = %g)", msg, v->mu_default, v->zone_blend);
            return FMU_ERROR;
        }
    }
    return FMU_OK;
}

FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[])
{
    const double g = VMB_GRAVITY;
    double Fz0_f, Fz0_r;
    int i;
    if (fabs(v->m - (v->m_s + v->m_uf + v->m_ur)) > 1e-6 * v->m) {
        fmu_log(inst, FMU_ERROR, "m = %g must equal m_s + m_uf + m_ur = %g", v->m, v->m_s + v->m_uf + v->m_ur);
        return FMU_ERROR;
    }
    if (!(v->steer_min < v->steer_max) || !(v->steer_rate_min < 0.0 && v->steer_rate_max > 0.0)) {
        fmu_log(inst, FMU_ERROR, "steering limits: need steer_min < steer_max (%g, %g) and steer_rate_min < 0 < steer_rate_max (%g, %g)",
                v->steer_min, v->steer_max, v->steer_rate_min, v->steer_rate_max);
        return FMU_ERROR;
    }
    if (v->h_s <= v->R_w) {
        fmu_log(inst, FMU_ERROR, "h_s = %g must be above the wheel centre R_w = %g", v->h_s, v->R_w);
        return FMU_ERROR;
    }
    if (v->internal_step > 1e-3 * (1.0 + 1e-9)) {
        fmu_log(inst, FMU_ERROR,
                "internal_step = %g s is above 1 ms: the wheel-slip dynamics (time constant ~1 ms) need an RK4 step of 1 ms or less",
                v->internal_step);
        return FMU_ERROR;
    }
    if (v->steer0 < v->steer_min || v->steer0 > v->steer_max) {
        fmu_log(inst, FMU_ERROR, "steer0 = %g is outside [steer_min, steer_max] = [%g, %g]", v->steer0, v->steer_min, v->steer_max);
        return FMU_ERROR;
    }
    if (check_track_and_zones(inst, v) != FMU_OK) return FMU_ERROR;

    /* static equilibrium: tyre deflections as CommonRoad's init_mb; unlike init_mb (z = 0) the
     * sprung mass starts settled (zero suspension deflection: heave and pitch from the axles) */
    for (i = 0; i < MODEL_N_STATES; i++) x[i] = 0.0;
    Fz0_f = v->m_s * g * v->b / (v->a + v->b) + v->m_uf * g;
    Fz0_r = v->m_s * g * v->a / (v->a + v->b) + v->m_ur * g;
    x[STATE_x] = v->x0;
    x[STATE_y] = v->y0;
    x[STATE_yaw] = v->yaw0;
    x[STATE_vx] = v->vx0;
    x[STATE_steer] = v->steer0;
    x[STATE_z_f] = Fz0_f / (2.0 * v->K_zt);
    x[STATE_z_r] = Fz0_r / (2.0 * v->K_zt);
    x[STATE_z] = (v->b * x[STATE_z_f] + v->a * x[STATE_z_r]) / (v->a + v->b);
    x[STATE_pitch] = (x[STATE_z_r] - x[STATE_z_f]) / (v->a + v->b);
    x[STATE_omega_lf] = x[STATE_omega_rf] = x[STATE_omega_lr] = x[STATE_omega_rr] = v->vx0 / v->R_w;
    return FMU_OK;
}

bool model_derivatives(const FmuInstance *inst, const ModelVariables *v, double t, const double x[],
                       double dx[])
{
    actuation act;
    double mu[4];
    if (fabs(x[STATE_roll]) > v->roll_limit) {
        fmu_log(inst, FMU_ERROR,
                "vehicle rolled over at t = %g: roll = %g rad beyond roll_limit = %g rad (the MB model has no bump stops and is not valid there)",
                t, x[STATE_roll], v->roll_limit);
        return false;
    }
    if (evaluate(v, x, dx, &act, mu, NULL) != 0) {
        fmu_log(inst, FMU_ERROR, "vehicle derivative is not finite at t = %g (vx = %g, vy = %g, yaw_rate = %g)",
                t, x[STATE_vx], x[STATE_vy], x[STATE_yaw_rate]);
        return false;
    }
    return true;
}

void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[])
{
    double dx[MODEL_N_STATES];
    actuation act;
    double mu[4];
    vmb_aux aux;
    (void)inst;
    (void)t;
    memset(&aux, 0, sizeof aux);
    (void)evaluate(v, x, dx, &act, mu, &aux);
    v->vx = x[STATE_vx];
    v->vy = x[STATE_vy];
    v->yaw_rate = x[STATE_yaw_rate];
    v->x = x[STATE_x];
    v->y = x[STATE_y];
    v->yaw = x[STATE_yaw];
    v->roll = x[STATE_roll];
    v->pitch = x[STATE_pitch];
    v->heave = x[STATE_z];
    v->steer = x[STATE_steer];
    v->speed = sqrt(x[STATE_vx] * x[STATE_vx] + x[STATE_vy] * x[STATE_vy]);
    v->ax = aux.sum_fx_body / v->m;
    v->ay = aux.sum_fy_body / v->m;
    v->omega_lf = x[STATE_omega_lf] > 0.0 ? x[STATE_omega_lf] : 0.0;
    v->omega_rf = x[STATE_omega_rf] > 0.0 ? x[STATE_omega_rf] : 0.0;
    v->omega_lr = x[STATE_omega_lr] > 0.0 ? x[STATE_omega_lr] : 0.0;
    v->omega_rr = x[STATE_omega_rr] > 0.0 ? x[STATE_omega_rr] : 0.0;
    v->slip_angle_lf = aux.alpha[0]; v->slip_angle_rf = aux.alpha[1];
    v->slip_angle_lr = aux.alpha[2]; v->slip_angle_rr = aux.alpha[3];
    v->slip_ratio_lf = aux.slip[0]; v->slip_ratio_rf = aux.slip[1];
    v->slip_ratio_lr = aux.slip[2]; v->slip_ratio_rr = aux.slip[3];
    v->mu_lf = mu[0]; v->mu_rf = mu[1]; v->mu_lr = mu[2]; v->mu_rr = mu[3];
    v->fz_lf = aux.F_z[0]; v->fz_rf = aux.F_z[1]; v->fz_lr = aux.F_z[2]; v->fz_rr = aux.F_z[3];
    if (v->track_segment_count > 0) {
        const vtrack tr = track_of(v);
        vtrack_project(&tr, x[STATE_x], x[STATE_y], -1, &v->s_track, &v->d_track);
    } else {
        v->s_track = 0.0;
        v->d_track = 0.0;
    }
    v->accel_cmd = act.accel;
    {
        const double applied = aux.torque[0] + aux.torque[1] + aux.torque[2] + aux.torque[3];
        v->drive_torque = act.drive > 0.0 ? applied : 0.0;
        v->brake_torque = act.brake > 0.0 ? -applied : 0.0;
    }
}
