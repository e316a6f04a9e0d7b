/* Null model callbacks: nothing to integrate; the output copies the input. */
#include "fmu_model.h"

FmuStatus model_initialize(const FmuInstance *inst, ModelVariables *v, double x[])
{
    (void)inst;
    (void)v;
    (void)x;
    return FMU_OK;
}

bool model_derivatives(const FmuInstance *inst, const ModelVariables *v, double t, const double x[],
                       double dx[])
{
    (void)inst;
    (void)v;
    (void)t;
    (void)x;
    (void)dx;
    return true;
}

void model_outputs(const FmuInstance *inst, ModelVariables *v, double t, const double x[])
{
    (void)inst;
    (void)t;
    (void)x;
    v->y = v->u;
}
