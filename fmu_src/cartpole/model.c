/* Cart-pole model callbacks: Gymnasium CartPole's equations of motion in continuous time,
 * extended by aerodynamic generalized forces Qx (on x) and Qtheta (on theta):
 *   temp        = (F + Qx + m_p l theta_dot^2 sin(theta)) / (m_c + m_p)
 *   theta_ddot  = (g sin(theta) - cos(theta) temp + Qtheta / (m_p l))
 *                 / (l (4/3 - m_p cos^2(theta) / (m_c + m_p)))
 *   x_ddot      = temp - m_p l theta_ddot cos(theta) / (m_c + m_p)
 * with l the half-length. For Qx = Qtheta = 0 these are Gymnasium's equations exactly.
 * Wind model and derivation: docs/plant_models.md. */
#include <math.h>

#include "drag_integrals.h"
#include "fmu_model.h"

typedef struct {
    double force;  /* Qx */
    double torque; /* Qtheta */
} Aero;

static double saturate(double value, double limit)
{
    return value > limit ? limit : (value < -limit ? -limit : value);
}

/* Pole point at distance s from the pivot: normal (increasing-theta direction) velocity
 * x_dot cos(theta) + s theta_dot; the wind's normal component is W cos(theta); so the relative
 * normal air speed is (W - x_dot) cos(theta) - s theta_dot. */
static Aero aero_raw(const ModelVariables *v, double wind, double x_dot, double theta, double theta_dot)
{
    double q = 0.5 * v->air_density * v->drag_coefficient * v->pole_diameter;
    double m0, m1, rel = wind - x_dot;
    Aero a;
    drag_moments(rel * cos(theta), theta_dot, 2.0 * v->half_length, &m0, &m1);
    a.force = cos(theta) * q * m0 + 0.5 * v->air_density * v->cart_drag_area * fabs(rel) * rel;
    a.torque = q * m1;
    return a;
}

static Aero aero(const ModelVariables *v, double x_dot, double theta, double theta_dot)
{
    Aero a = aero_raw(v, v->wind_speed, x_dot, theta, theta_dot);
    if (!v->still_air_drag) {
        Aero still = aero_raw(v, 0.0, x_dot, theta, theta_dot);
        a.force -= still.force;
        a.torque -= still.torque;
    }
    return a;
}

FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[])
{
    (void)inst;
    x[STATE_x] = v->x0;
    x[STATE_x_dot] = v->x_dot0;
    x[STATE_theta] = v->theta0;
    x[STATE_theta_dot] = v->theta_dot0;
    return FMU_OK;
}

bool model_derivatives(const FmuInstance *inst, const ModelVariables *v, double t, const double x[],
                       double dx[])
{
    double mc = v->m_cart, mp = v->m_pole, l = v->half_length, total = mc + mp;
    double th = x[STATE_theta], thd = x[STATE_theta_dot];
    double s = sin(th), c = cos(th);
    Aero a = aero(v, x[STATE_x_dot], th, thd);
    double temp = (saturate(v->force, v->max_force) + a.force + mp * l * thd * thd * s) / total;
    double th_acc = (v->g * s - c * temp + a.torque / (mp * l)) / (l * (4.0 / 3.0 - mp * c * c / total));
    (void)inst;
    (void)t;
    dx[STATE_x] = x[STATE_x_dot];
    dx[STATE_x_dot] = temp - mp * l * th_acc * c / total;
    dx[STATE_theta] = thd;
    dx[STATE_theta_dot] = th_acc;
    return true;
}

void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[])
{
    Aero a = aero(v, x[STATE_x_dot], x[STATE_theta], x[STATE_theta_dot]);
    (void)inst;
    (void)t;
    v->x = x[STATE_x];
    v->x_dot = x[STATE_x_dot];
    v->theta = x[STATE_theta];
    v->theta_dot = x[STATE_theta_dot];
    v->wind_force = a.force;
    v->wind_torque = a.torque;
    v->force_applied = saturate(v->force, v->max_force);
}
