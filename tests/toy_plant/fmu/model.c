/* ToySled model callbacks: x'' = (push - friction x') / mass. */
#include "fmu_model.h"

FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[])
{
    (void)inst;
    x[STATE_pos] = v->pos0;
    x[STATE_vel] = v->vel0;
    return FMU_OK;
}

bool model_derivatives(const FmuInstance *inst, const ModelVariables *v, double t, const double x[],
                       double dx[])
{
    (void)inst;
    (void)t;
    dx[STATE_pos] = x[STATE_vel];
    dx[STATE_vel] = (v->push - v->friction * x[STATE_vel]) / v->mass;
    return true;
}

void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[])
{
    (void)inst;
    (void)t;
    v->pos = x[STATE_pos];
    v->vel = x[STATE_vel];
}
