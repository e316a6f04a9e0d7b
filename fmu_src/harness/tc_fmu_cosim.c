/* A minimal FMI 2.0 co-simulation master in C: the native controller FMU in closed loop with a
 * plant FMU (both dlopened from their unzipped folders), then the controller's error paths.
 * valgrind runs it (tests/test_native_controller_fmu.py: memcheck over a whole run); it also shows
 * the controller FMU loading in a master that has no Python.
 *
 * Usage (value references as comma-separated lists, read from the modelDescription by the test):
 *   tc_fmu_cosim CTL_DIR CTL_ID CTL_GUID PLANT_DIR PLANT_ID PLANT_GUID STEPS H
 *                CTL_INPUTS CTL_ACTIONS PLANT_OUTPUTS PLANT_INPUTS PLANT_START_VR PLANT_START
 *                CTL_SAMPLES_VR SAMPLES CTL_FEEDBACK_VR
 * Prints the plant outputs after the run: "final <v0> <v1> ...". Exit status 0 when every call
 * returned what it should. */
#include <dlfcn.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "harness_expect.h"

#define MAXV 16

typedef struct {
    void *lib;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetStringTYPE *set_string;
    fmi2GetFMUstateTYPE *get_state;
    fmi2DoStepTYPE *do_step;
} Fmu;

static int errors_logged;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list ap;
    (void)env;
    if (status >= fmi2Error) ++errors_logged;
    fprintf(stderr, "[%s %s] ", name, category);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static int load(Fmu *f, const char *dir, const char *identifier)
{
    char path[4096];
    const char *id = path;
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, identifier);
    f->lib = dlopen(id, RTLD_NOW | RTLD_LOCAL);
    if (f->lib == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", id, dlerror());
        return 0;
    }
#define SYM(field, name)                                                                              \
    do {                                                                                              \
        *(void **)(&f->field) = dlsym(f->lib, name);                                                  \
        if (f->field == NULL) {                                                                       \
            fprintf(stderr, "%s: no %s\n", id, name);                                                 \
            return 0;                                                                                 \
        }                                                                                             \
    } while (0)
    SYM(instantiate, "fmi2Instantiate"); SYM(free_instance, "fmi2FreeInstance");
    SYM(setup, "fmi2SetupExperiment"); SYM(enter_init, "fmi2EnterInitializationMode");
    SYM(exit_init, "fmi2ExitInitializationMode"); SYM(terminate, "fmi2Terminate");
    SYM(get_real, "fmi2GetReal"); SYM(set_real, "fmi2SetReal"); SYM(set_integer, "fmi2SetInteger");
    SYM(set_string, "fmi2SetString"); SYM(get_state, "fmi2GetFMUstate"); SYM(do_step, "fmi2DoStep");
    return 1;
}

static size_t parse_vrs(const char *s, fmi2ValueReference *out)
{
    size_t n = 0;
    char *end;
    while (*s != '\0' && n < MAXV) {
        out[n++] = (fmi2ValueReference)strtoul(s, &end, 10);
        if (end == s) return 0; /* not a number */
        s = (*end == ',') ? end + 1 : end;
    }
    return n;
}

static fmi2Component instantiate(Fmu *f, const char *name, const char *guid, const char *dir,
                                 const fmi2CallbackFunctions *cb)
{
    char uri[4200];
    fmi2Component c;
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    c = f->instantiate(name, fmi2CoSimulation, guid, uri, cb, fmi2False, fmi2False);
    if (c != NULL && f->setup(c, fmi2False, 0.0, 0.0, fmi2False, 0.0) != fmi2OK) return NULL;
    return c;
}

int main(int argc, char **argv)
{
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    Fmu ctl, plant;
    fmi2Component c, p;
    fmi2ValueReference c_in[MAXV], c_out[MAXV], p_out[MAXV], p_in[MAXV], p_start, c_k, c_fb;
    size_t n_c_in, n_c_out, n_p_out, n_p_in, i;
    double x[MAXV], u[MAXV], start, h, nan_value = nan("");
    long steps, k;
    int samples, failures = 0, before;
    fmi2Integer samples_value;
    fmi2String bogus = "bogus";
    fmi2FMUstate state = NULL;

    if (argc != 18) {
        fprintf(stderr, "usage: see the header of tc_fmu_cosim.c\n");
        return 2;
    }
    steps = strtol(argv[7], NULL, 10);
    h = strtod(argv[8], NULL);
    n_c_in = parse_vrs(argv[9], c_in);
    n_c_out = parse_vrs(argv[10], c_out);
    n_p_out = parse_vrs(argv[11], p_out);
    n_p_in = parse_vrs(argv[12], p_in);
    p_start = (fmi2ValueReference)strtoul(argv[13], NULL, 10);
    start = strtod(argv[14], NULL);
    c_k = (fmi2ValueReference)strtoul(argv[15], NULL, 10);
    samples = (int)strtol(argv[16], NULL, 10);
    c_fb = (fmi2ValueReference)strtoul(argv[17], NULL, 10);
    if (n_c_in != n_p_out || n_c_out != n_p_in || !load(&ctl, argv[1], argv[2]) || !load(&plant, argv[4], argv[5])) return 2;

    /* ---- closed loop ---- */
    c = instantiate(&ctl, "controller", argv[3], argv[1], &cb);
    p = instantiate(&plant, "plant", argv[6], argv[4], &cb);
    if (c == NULL || p == NULL) return 2;
    samples_value = samples;
    EXPECT(ctl.set_integer(c, &c_k, 1, &samples_value) == fmi2OK);
    EXPECT(plant.set_real(p, &p_start, 1, &start) == fmi2OK);
    EXPECT(plant.enter_init(p) == fmi2OK && plant.exit_init(p) == fmi2OK);
    EXPECT(ctl.enter_init(c) == fmi2OK && ctl.exit_init(c) == fmi2OK);
    for (k = 0; k < steps && failures == 0; ++k) {
        double t = (double)k * h;
        EXPECT(plant.get_real(p, p_out, n_p_out, x) == fmi2OK);
        EXPECT(ctl.set_real(c, c_in, n_c_in, x) == fmi2OK);
        EXPECT(ctl.do_step(c, t, h, fmi2True) == fmi2OK);
        EXPECT(ctl.get_real(c, c_out, n_c_out, u) == fmi2OK);
        EXPECT(plant.set_real(p, p_in, n_p_in, u) == fmi2OK);
        EXPECT(plant.do_step(p, t, h, fmi2True) == fmi2OK);
    }
    EXPECT(plant.get_real(p, p_out, n_p_out, x) == fmi2OK);
    printf("final");
    for (i = 0; i < n_p_out; ++i) printf(" %.17g", x[i]);
    printf("\n");

    /* ---- error paths on the running controller ---- */
    before = errors_logged;
    EXPECT(ctl.set_real(c, c_in, 1, &nan_value) == fmi2Error);           /* non-finite input */
    EXPECT(ctl.get_state(c, &state) == fmi2Error);                      /* no FMU state */
    EXPECT(ctl.set_string(c, &c_fb, 1, &bogus) == fmi2Error);           /* fixed parameter in step mode */
    EXPECT(ctl.terminate(c) == fmi2OK && plant.terminate(p) == fmi2OK);
    ctl.free_instance(c);
    plant.free_instance(p);

    /* ---- a bad parameter: initialization refuses it, the instance is freed cleanly ---- */
    c = instantiate(&ctl, "controller2", argv[3], argv[1], &cb);
    EXPECT(c != NULL);
    if (c != NULL) {
        EXPECT(ctl.set_string(c, &c_fb, 1, &bogus) == fmi2OK);
        EXPECT(ctl.enter_init(c) == fmi2OK);
        EXPECT(ctl.exit_init(c) == fmi2Error);
        EXPECT(ctl.do_step(c, 0.0, h, fmi2True) == fmi2Error);
        ctl.free_instance(c);
    }
    EXPECT(errors_logged - before >= 5); /* every refusal logged a message */
    dlclose(ctl.lib);
    dlclose(plant.lib);
    if (failures != 0) fprintf(stderr, "%d failures\n", failures);
    return failures == 0 ? 0 : 1;
}
