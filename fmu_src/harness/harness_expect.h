/* EXPECT(cond) for the C masters of the harness: a failed check is printed with its line and
 * counted in the caller's `int failures`, and the master goes on, so one run reports every check
 * that failed (its exit status is then nonzero). */
#ifndef HARNESS_EXPECT_H
#define HARNESS_EXPECT_H

#include <stdio.h>

#define EXPECT(cond)                                                                                  \
    do {                                                                                              \
        if (!(cond)) {                                                                                \
            fprintf(stderr, "line %d: expected %s\n", __LINE__, #cond);                               \
            failures++;                                                                               \
        }                                                                                             \
    } while (0)

#endif
