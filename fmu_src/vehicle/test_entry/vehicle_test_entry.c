/* Test entry point: a small shared library (built by plant_models.vehicle.build_test_library)
 * that exposes the C model's state derivative to Python through ctypes, so that tests can
 * compare it with the reference implementation on the reference's own inputs. Not part of
 * the FMU. */
#include "../vehicle_mb.h"

#include <stddef.h>

#if defined(_WIN32)
#define VMB_EXPORT __declspec(dllexport)
#else
#define VMB_EXPORT __attribute__((visibility("default")))
#endif

#define VMB_STR(name) #name ","
static const char vmb_param_names[] = VMB_PARAM_LIST(VMB_STR);
#undef VMB_STR

#define VMB_COUNT(name) +1
enum { VMB_N_PARAMS = 0 VMB_PARAM_LIST(VMB_COUNT) };
#undef VMB_COUNT

static void unpack(const double *flat, vmb_params *p)
{
    size_t i = 0;
#define VMB_UNPACK(name) p->name = flat[i++];
    VMB_PARAM_LIST(VMB_UNPACK)
#undef VMB_UNPACK
}

/* Comma-separated parameter names, in the order the flat parameter array uses. */
VMB_EXPORT const char *vmb_test_param_names(void) { return vmb_param_names; }
VMB_EXPORT int vmb_test_param_count(void) { return VMB_N_PARAMS; }

/* Reference formulation, raw inputs u = (steering rate, acceleration), mu = 1. */
VMB_EXPORT int vmb_test_reference_derivative(const double *params, const double *x,
                                             const double *u, double *f)
{
    vmb_params p;
    if (params == NULL || x == NULL || u == NULL || f == NULL) return -2;
    unpack(params, &p);
    return vmb_reference_derivative(&p, x, u, f);
}

/* mode 0: reference, 1: plant, 2: plant with the reference's tyre formulas. Explicit wheel
 * torques and per-wheel friction; aux_out (may be
 * NULL) receives F_z[4], F_x[4], F_y[4], slip[4], alpha[4]. */
VMB_EXPORT int vmb_test_derivative(const double *params, int mode, double v_eps, const double *x,
                                   double steer_rate, const double *wheel_torque, double accel,
                                   const double *mu, double *f, double *aux_out)
{
    vmb_params p;
    vmb_options opt;
    vmb_aux aux;
    int rc, i;
    if (params == NULL || x == NULL || wheel_torque == NULL || mu == NULL || f == NULL) return -2;
    unpack(params, &p);
    opt.mode = (mode == 0) ? VMB_MODE_REFERENCE : VMB_MODE_PLANT;
    opt.v_eps = v_eps;
    opt.reference_tyre = (mode == 2);
    opt.slip_control = 0.0;
    rc = vmb_derivative(&p, &opt, x, steer_rate, wheel_torque, accel, mu, f, &aux);
    if (aux_out != NULL)
        for (i = 0; i < 4; i++) {
            aux_out[i] = aux.F_z[i]; aux_out[4 + i] = aux.F_x[i]; aux_out[8 + i] = aux.F_y[i];
            aux_out[12 + i] = aux.slip[i]; aux_out[16 + i] = aux.alpha[i];
        }
    return rc;
}
