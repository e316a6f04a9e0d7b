/* The native controller FMU's FMI 3.0 build driven from C (dlopened from its unzipped folder):
 * a closed loop against the Pendulum FMU's equation integrated here (semi-implicit Euler at the
 * communication step: close enough for the controller to swing it up), Float64 / Int32 / String
 * get and set, then the refusals (a non-finite input, FMU state, a fixed parameter in step mode,
 * a too long String, a bad parameter at initialization) and a reset with a second
 * initialisation. valgrind runs it (tests/test_native_controller_fmu.py) beside tc_fmu_cosim.c,
 * the FMI 2 master.
 *
 * Usage: tc_fmu3_drive DIR IDENTIFIER TOKEN STEPS H VR_THETA VR_THETA_DOT VR_U VR_SAMPLES SAMPLES VR_FEEDBACK */
#include <dlfcn.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "harness_expect.h"

static int errors_logged;

static void logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    if (status >= fmi3Error) ++errors_logged;
    fprintf(stderr, "[%s] %s\n", category, message);
}

int main(int argc, char **argv)
{
    char path[4096], resources[4200];
    void *lib;
    fmi3InstantiateCoSimulationTYPE *instantiate;
    fmi3FreeInstanceTYPE *free_instance;
    fmi3EnterInitializationModeTYPE *enter_init;
    fmi3ExitInitializationModeTYPE *exit_init;
    fmi3TerminateTYPE *terminate;
    fmi3ResetTYPE *reset;
    fmi3GetFloat64TYPE *get_f64;
    fmi3SetFloat64TYPE *set_f64;
    fmi3SetInt32TYPE *set_i32;
    fmi3GetStringTYPE *get_str;
    fmi3SetStringTYPE *set_str;
    fmi3GetFMUStateTYPE *get_state;
    fmi3DoStepTYPE *do_step;
    fmi3Instance c;
    fmi3ValueReference vr_x[2], vr_u, vr_k, vr_fb;
    fmi3Float64 x[2] = {3.141592653589793, 0.0}, u = 0.0, nan_value = nan("");
    fmi3Int32 samples;
    fmi3String value = NULL, bogus = "bogus";
    fmi3FMUState state = NULL;
    fmi3Boolean event = fmi3False, terminate_flag = fmi3False, early = fmi3False;
    fmi3Float64 last_t = 0.0;
    char long_value[200];
    long steps, k;
    double h;
    int failures = 0, before;

    if (argc != 12) {
        fprintf(stderr, "usage: see the header of tc_fmu3_drive.c\n");
        return 2;
    }
    snprintf(path, sizeof path, "%s/binaries/x86_64-linux/%s.so", argv[1], argv[2]);
    snprintf(resources, sizeof resources, "%s/resources/", argv[1]);
    steps = strtol(argv[4], NULL, 10);
    h = strtod(argv[5], NULL);
    vr_x[0] = (fmi3ValueReference)strtoul(argv[6], NULL, 10);
    vr_x[1] = (fmi3ValueReference)strtoul(argv[7], NULL, 10);
    vr_u = (fmi3ValueReference)strtoul(argv[8], NULL, 10);
    vr_k = (fmi3ValueReference)strtoul(argv[9], NULL, 10);
    samples = (fmi3Int32)strtol(argv[10], NULL, 10);
    vr_fb = (fmi3ValueReference)strtoul(argv[11], NULL, 10);
    lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (lib == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", path, dlerror());
        return 2;
    }
#define SYM(var, name)                                                                                \
    do {                                                                                              \
        *(void **)(&var) = dlsym(lib, name);                                                          \
        if (var == NULL) {                                                                            \
            fprintf(stderr, "no %s\n", name);                                                         \
            return 2;                                                                                 \
        }                                                                                             \
    } while (0)
    SYM(instantiate, "fmi3InstantiateCoSimulation"); SYM(free_instance, "fmi3FreeInstance");
    SYM(enter_init, "fmi3EnterInitializationMode"); SYM(exit_init, "fmi3ExitInitializationMode");
    SYM(terminate, "fmi3Terminate"); SYM(get_f64, "fmi3GetFloat64"); SYM(set_f64, "fmi3SetFloat64");
    SYM(set_i32, "fmi3SetInt32"); SYM(get_str, "fmi3GetString"); SYM(set_str, "fmi3SetString");
    SYM(get_state, "fmi3GetFMUState"); SYM(do_step, "fmi3DoStep"); SYM(reset, "fmi3Reset");

    c = instantiate("controller", argv[3], resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                    logger, NULL);
    if (c == NULL) return 2;
    EXPECT(set_i32(c, &vr_k, 1, &samples, 1) == fmi3OK);
    EXPECT(enter_init(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) == fmi3OK);
    EXPECT(get_str(c, &vr_fb, 1, &value, 1) == fmi3OK && value != NULL && strcmp(value, "toast") == 0);
    EXPECT(exit_init(c) == fmi3OK);
    for (k = 0; k < steps && failures == 0; ++k) {
        double t = (double)k * h;
        EXPECT(set_f64(c, vr_x, 2, x, 2) == fmi3OK);
        EXPECT(do_step(c, t, h, fmi3True, &event, &terminate_flag, &early, &last_t) == fmi3OK);
        EXPECT(get_f64(c, &vr_u, 1, &u, 1) == fmi3OK);
        x[1] += h * (15.0 * sin(x[0]) + 3.0 * u); /* the Pendulum FMU's rod, m = l = 1, g = 10 (theta = 0 up) */
        x[0] += h * x[1];
    }
    printf("final %.17g %.17g\n", x[0], x[1]);

    before = errors_logged;
    memset(long_value, 'x', sizeof long_value - 1);
    long_value[sizeof long_value - 1] = '\0';
    value = long_value;
    EXPECT(set_f64(c, vr_x, 1, &nan_value, 1) == fmi3Error);
    EXPECT(get_state(c, &state) == fmi3Error);
    EXPECT(set_str(c, &vr_fb, 1, &bogus, 1) == fmi3Error); /* fixed parameter in step mode */
    /* reset frees the controller; a second initialisation builds a new one */
    EXPECT(reset(c) == fmi3OK);
    EXPECT(set_i32(c, &vr_k, 1, &samples, 1) == fmi3OK);
    EXPECT(enter_init(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) == fmi3OK && exit_init(c) == fmi3OK);
    EXPECT(set_f64(c, vr_x, 2, x, 2) == fmi3OK);
    EXPECT(do_step(c, 0.0, h, fmi3True, &event, &terminate_flag, &early, &last_t) == fmi3OK);
    EXPECT(terminate(c) == fmi3OK);
    free_instance(c);

    c = instantiate("controller2", argv[3], resources, fmi3False, fmi3False, fmi3False, fmi3False, NULL, 0, NULL,
                    logger, NULL);
    EXPECT(c != NULL);
    if (c != NULL) {
        EXPECT(set_str(c, &vr_fb, 1, &value, 1) == fmi3Error); /* 199 bytes: longer than 63 */
        EXPECT(set_str(c, &vr_fb, 1, &bogus, 1) == fmi3OK);
        EXPECT(enter_init(c, fmi3False, 0.0, 0.0, fmi3False, 0.0) == fmi3OK);
        EXPECT(exit_init(c) == fmi3Error);
        EXPECT(do_step(c, 0.0, h, fmi3True, &event, &terminate_flag, &early, &last_t) == fmi3Error);
        free_instance(c);
    }
    EXPECT(errors_logged - before >= 6);
    dlclose(lib);
    if (failures != 0) fprintf(stderr, "%d failures\n", failures);
    return failures == 0 ? 0 : 1;
}
