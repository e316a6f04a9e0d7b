/* Binds the few glibc functions whose default symbol version is newer than GLIBC_2.17 (the
 * manylinux2014 baseline) to their older versions, so a binary built on a new glibc loads on an
 * old one (Debian 11, Ubuntu 20.04, RHEL 8; tests/test_fmu_portability.py checks every FMU).
 *
 * CMake forces this file into every translation unit of the FMUs and of libtoast_native with
 * `-include` (fmu_src/common/glibc_compat.cmake), on x86_64 glibc only; nothing includes it by
 * hand. It declares nothing: a `.symver` directive only renames the references an object file
 * makes to the function, so a unit that does not call the function is unchanged.
 *
 * - libm (GLIBC_2.27: expf, exp2f, logf, log2f, powf; GLIBC_2.29: exp, exp2, log, log2, pow;
 *   GLIBC_2.38: fmod, fmodf): the new versions only dropped the SVID error wrapper. On one glibc
 *   both versions compute with the same code (glibc 2.36: identical bits over 10^7 arguments
 *   each, fmu_src/README.md "Portable binaries"); an older glibc answers with its own, older
 *   implementations, which may differ in the last bit.
 * - libpthread (GLIBC_2.34: pthread_create, pthread_join, pthread_detach): glibc 2.34 moved them
 *   into libc and kept the GLIBC_2.2.5 versions there; before 2.34 they live in libpthread.so.0,
 *   so a binary using them also links that library (glibc_compat.cmake: toast_portable_glibc
 *   with THREADS). */
#ifndef TOAST_GLIBC_COMPAT_H
#define TOAST_GLIBC_COMPAT_H

#if !defined(__x86_64__)
#error "glibc_compat.h names x86_64 symbol versions (GLIBC_2.2.5); CMake adds it on x86_64 only"
#endif

#define TOAST_GLIBC_OLD(fn) __asm__(".symver " #fn "," #fn "@GLIBC_2.2.5");

TOAST_GLIBC_OLD(exp)
TOAST_GLIBC_OLD(exp2)
TOAST_GLIBC_OLD(log)
TOAST_GLIBC_OLD(log2)
TOAST_GLIBC_OLD(pow)
TOAST_GLIBC_OLD(expf)
TOAST_GLIBC_OLD(exp2f)
TOAST_GLIBC_OLD(logf)
TOAST_GLIBC_OLD(log2f)
TOAST_GLIBC_OLD(powf)
TOAST_GLIBC_OLD(fmod)
TOAST_GLIBC_OLD(fmodf)
TOAST_GLIBC_OLD(pthread_create)
TOAST_GLIBC_OLD(pthread_join)
TOAST_GLIBC_OLD(pthread_detach)

#undef TOAST_GLIBC_OLD

#endif /* TOAST_GLIBC_COMPAT_H */
