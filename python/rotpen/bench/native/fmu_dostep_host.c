/* A minimal native FMI 2.0 co-simulation host: loads a RotpenPlant binary, steps it N times
 * at 1 ms with a varying input, and prints the mean cost of fmi2SetReal + fmi2DoStep in ns.
 * Built and run by `rotpen bench` to measure the FMU's own cost without a Python host.
 * usage: fmu_dostep_host LIB.so GUID RESOURCE_URI STEPS VR_INPUT */
#include <dlfcn.h>
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <time.h>

typedef void *fmi2Component;
typedef int fmi2Status;
typedef struct {
    void (*logger)(void *, const char *, fmi2Status, const char *, const char *, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(void *, fmi2Status);
    void *componentEnvironment;
} fmi2CallbackFunctions;

typedef fmi2Component (*Instantiate)(const char *, int, const char *, const char *,
                                     const fmi2CallbackFunctions *, int, int);
typedef fmi2Status (*Setup)(fmi2Component, int, double, double, int, double);
typedef fmi2Status (*Plain)(fmi2Component);
typedef fmi2Status (*SetReal)(fmi2Component, const unsigned int *, size_t, const double *);
typedef fmi2Status (*DoStep)(fmi2Component, double, double, int);
typedef void (*FreeInstance)(fmi2Component);

static void quiet(void *env, const char *n, fmi2Status s, const char *c, const char *m, ...) {
    (void)env; (void)n; (void)s; (void)c; (void)m;
}

#define LOAD(type, name)                                                      \
    type name = (type)dlsym(lib, #name);                                      \
    if (!name) { fprintf(stderr, "missing %s\n", #name); return 2; }

int main(int argc, char **argv) {
    if (argc != 6) { fprintf(stderr, "usage: %s LIB GUID URI STEPS VR\n", argv[0]); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "%s\n", dlerror()); return 2; }
    LOAD(Instantiate, fmi2Instantiate);
    LOAD(Setup, fmi2SetupExperiment);
    LOAD(Plain, fmi2EnterInitializationMode);
    LOAD(Plain, fmi2ExitInitializationMode);
    LOAD(SetReal, fmi2SetReal);
    LOAD(DoStep, fmi2DoStep);
    LOAD(Plain, fmi2Terminate);
    LOAD(FreeInstance, fmi2FreeInstance);
    fmi2CallbackFunctions cb = {quiet, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("bench", 1 /* fmi2CoSimulation */, argv[2], argv[3], &cb, 0, 0);
    if (!c) { fprintf(stderr, "instantiate failed\n"); return 1; }
    if (fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) || fmi2EnterInitializationMode(c) ||
        fmi2ExitInitializationMode(c)) { fprintf(stderr, "init failed\n"); return 1; }
    long steps = atol(argv[4]);
    unsigned int vr = (unsigned int)atol(argv[5]);
    double t = 0.0, dt = 1e-3;
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (long k = 0; k < steps; k++) {
        double u = 0.5 * sin((double)k * 2e-3);
        if (fmi2SetReal(c, &vr, 1, &u) || fmi2DoStep(c, t, dt, 1)) {
            fprintf(stderr, "step %ld failed\n", k);
            return 1;
        }
        t += dt;
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    double ns = ((double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec)) / (double)steps;
    printf("%.3f\n", ns);
    fmi2Terminate(c);
    fmi2FreeInstance(c);
    return 0;
}
