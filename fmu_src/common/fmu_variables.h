/* Variable descriptors shared by the generated model header and the FMI layer. */
#ifndef FMU_VARIABLES_H
#define FMU_VARIABLES_H

#include <stdbool.h>
#include <stddef.h>

typedef enum { FMU_TYPE_FLOAT64, FMU_TYPE_INT32, FMU_TYPE_BOOLEAN, FMU_TYPE_STRING } FmuType;

/* String variables live in ModelVariables as char[FMU_STRING_CAPACITY] (plain data, so snapshots
 * still copy it whole): at most FMU_STRING_CAPACITY - 1 bytes, NUL-terminated. */
#define FMU_STRING_CAPACITY 64

typedef enum {
    FMU_CAUSALITY_INDEPENDENT,
    FMU_CAUSALITY_PARAMETER,
    FMU_CAUSALITY_INPUT,
    FMU_CAUSALITY_OUTPUT,
    FMU_CAUSALITY_LOCAL
} FmuCausality;

typedef enum {
    FMU_VARIABILITY_CONSTANT,
    FMU_VARIABILITY_FIXED,
    FMU_VARIABILITY_TUNABLE,
    FMU_VARIABILITY_DISCRETE,
    FMU_VARIABILITY_CONTINUOUS
} FmuVariability;

/* One entry per value reference; `offset` locates the value inside ModelVariables, `count` is
 * the number of elements (FMI 3 arrays; always 1 in FMI 2, where arrays are expanded). */
typedef struct {
    unsigned vr;
    const char *name;
    FmuType type;
    FmuCausality causality;
    FmuVariability variability;
    size_t offset;
    size_t count;
    bool positive; /* Float64: value must be > 0 */
    bool has_min;
    double min; /* Float64: value must be >= min */
    bool has_max;
    double max; /* Float64: value must be <= max */
} FmuVariable;

#endif
