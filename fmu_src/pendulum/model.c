/* Pendulum model callbacks: a uniform rod of mass m and length l on a pivot.
 *   theta_ddot = [ m g (l/2) sin(theta) + u_sat - damping theta_dot + tau_wind ] / (m l^2 / 3)
 * which for damping = 0 and zero wind is Gymnasium Pendulum-v1's
 *   theta_ddot = 3 g / (2 l) sin(theta) + 3 / (m l^2) u.
 * Crosswind drag and its closed form: docs/plant_models.md, common/drag_integrals.h. */
#include <math.h>

#include "drag_integrals.h"
#include "fmu_model.h"

static double saturate(double value, double limit)
{
    return value > limit ? limit : (value < -limit ? -limit : value);
}

/* Torque about the pivot from drag along the rod. A point at distance r moves with normal speed
 * r theta_dot; the wind's normal component (along the direction of increasing theta) is
 * -W cos(theta). */
static double wind_torque(const ModelVariables *v, double theta, double theta_dot)
{
    double q = 0.5 * v->air_density * v->drag_coefficient * v->pole_diameter;
    double m0, m1, tau;
    drag_moments(-v->wind_speed * cos(theta), theta_dot, v->l, &m0, &m1);
    tau = q * m1;
    if (!v->still_air_drag) {
        drag_moments(0.0, theta_dot, v->l, &m0, &m1);
        tau -= q * m1;
    }
    return tau;
}

FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[])
{
    (void)inst;
    x[STATE_theta] = v->theta0;
    x[STATE_theta_dot] = v->theta_dot0;
    return FMU_OK;
}

bool model_derivatives(const FmuInstance *inst, const ModelVariables *v, double t, const double x[],
                       double dx[])
{
    double inertia = v->m * v->l * v->l / 3.0;
    double torque = v->m * v->g * 0.5 * v->l * sin(x[STATE_theta]) + saturate(v->u, v->max_torque) -
                    v->damping * x[STATE_theta_dot] + wind_torque(v, x[STATE_theta], x[STATE_theta_dot]);
    (void)inst;
    (void)t;
    dx[STATE_theta] = x[STATE_theta_dot];
    dx[STATE_theta_dot] = torque / inertia;
    return true;
}

void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[])
{
    (void)inst;
    (void)t;
    v->theta = x[STATE_theta];
    v->theta_dot = x[STATE_theta_dot];
    v->wind_torque = wind_torque(v, x[STATE_theta], x[STATE_theta_dot]);
    v->u_applied = saturate(v->u, v->max_torque);
}
