/* A small thread pool per controller (no global state): n - 1 worker threads that wait on a
 * condition variable; tc_pool_run has every thread, the caller included, take the chunks of a
 * task one at a time (a counter under the mutex) and returns when all are done. A chunk's work
 * is fixed by its index, not by the thread that takes it, so a task that writes disjoint
 * outputs per chunk gives the same bits for any number of threads; taking chunks as they come,
 * and waiting only for the chunks in flight (not for every worker to have woken), keeps a thread
 * that the machine deschedules from holding the others up: on a core another process holds, a
 * worker may wake a time slice late, and then finds nothing left to take. */
#define _POSIX_C_SOURCE 200112L /* clock_gettime */
#include <stdlib.h>
#include <time.h>

#include "tc_internal.h"

typedef struct {
    TcPool *pool;
    int part;
} TcPoolArg;

/* How long a waiting thread keeps polling before it sleeps on the condition variable. A sleeping
 * thread's core goes idle, and in a virtual machine an idle virtual CPU is halted: waking it takes
 * the hypervisor's IPI and a host time slice, which on a contended host was milliseconds (the
 * vehicle's command on two threads, paced as in the race: median 77-84 ms, 42-64 ms with the
 * worker polling; docs/benchmarks.md). After a task of at least TC_POOL_POLL_CHUNKS chunks a
 * worker polls up to TC_POOL_SPIN_NS for the next one (the race's commands come 10-30 ms apart);
 * after a smaller one it sleeps at once (the pendulum's K = 1000, eight chunks a command 0.5 ms
 * apart: polling gained nothing there and doubled the run's CPU time). The caller polls up to
 * that long for the chunks still in flight (at most one per worker). */
#define TC_POOL_SPIN_NS 20000000L
#define TC_POOL_POLL_CHUNKS 16

static long elapsed_ns(const struct timespec *t0)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (long)(t.tv_sec - t0->tv_sec) * 1000000000L + (t.tv_nsec - t0->tv_nsec);
}

/* One round of polling: the mutex let go for a while (64 pause instructions) and taken again;
 * 0 once TC_POOL_SPIN_NS have passed since t0 (checked every 64th round). */
static int poll_round(TcPool *pool, const struct timespec *t0, int *round)
{
    int k;
    pthread_mutex_unlock(&pool->mu);
    for (k = 0; k < 64; ++k) {
#if defined(__x86_64__) || defined(__i386__)
        __builtin_ia32_pause();
#endif
    }
    pthread_mutex_lock(&pool->mu);
    return (++*round & 63) != 0 || elapsed_ns(t0) <= TC_POOL_SPIN_NS;
}

/* Chunks of the current task until none is left; the mutex is held on entry and on return. */
static void take_chunks(TcPool *pool, int thread)
{
    while (pool->next < pool->chunks) {
        const TcPoolTask task = pool->task;
        void *data = pool->data;
        const int chunks = pool->chunks, c = pool->next++;
        pool->in_flight += 1;
        pthread_mutex_unlock(&pool->mu);
        task(data, c, chunks, thread);
        pthread_mutex_lock(&pool->mu);
        if (--pool->in_flight == 0 && pool->next >= pool->chunks)
            pthread_cond_signal(&pool->done);
    }
}

static void *worker(void *p)
{
    const TcPoolArg *arg = (const TcPoolArg *)p;
    TcPool *pool = arg->pool;
    unsigned long seen = 0;
    pthread_mutex_lock(&pool->mu);
    for (;;) {
        {
            struct timespec t0;
            int round = 0;
            clock_gettime(CLOCK_MONOTONIC, &t0);
            while (pool->chunks >= TC_POOL_POLL_CHUNKS && pool->generation == seen && !pool->stop &&
                   poll_round(pool, &t0, &round)) {
            }
        }
        while (pool->generation == seen && !pool->stop)
            pthread_cond_wait(&pool->go, &pool->mu);
        if (pool->stop) {
            pthread_mutex_unlock(&pool->mu);
            return NULL;
        }
        seen = pool->generation;
        take_chunks(pool, arg->part); /* none left when it woke late: back to waiting */
    }
}

int tc_pool_init(TcPool *pool, int n)
{
    int i;
    pool->n = 1;
    pool->started = 0;
    pool->generation = 0;
    pool->in_flight = 0;
    pool->stop = 0;
    pool->chunks = 0;
    pool->next = 0;
    pool->threads = NULL;
    pool->args = NULL;
    if (n <= 1)
        return 0;
    if (n > TC_MAX_THREADS)
        return -1;
    pool->threads = malloc(sizeof(pthread_t) * (size_t)(n - 1));
    pool->args = malloc(sizeof(TcPoolArg) * (size_t)(n - 1));
    if (pool->threads == NULL || pool->args == NULL) {
        free(pool->threads);
        free(pool->args);
        pool->threads = NULL;
        pool->args = NULL;
        return -1;
    }
    if (pthread_mutex_init(&pool->mu, NULL) != 0)
        goto fail_alloc;
    if (pthread_cond_init(&pool->go, NULL) != 0)
        goto fail_mu;
    if (pthread_cond_init(&pool->done, NULL) != 0)
        goto fail_go;
    pool->n = n;
    for (i = 0; i < n - 1; ++i) {
        TcPoolArg *a = (TcPoolArg *)pool->args + i;
        a->pool = pool;
        a->part = i + 1;
        if (pthread_create(&pool->threads[i], NULL, worker, a) != 0)
            break;
        pool->started = i + 1;
    }
    if (pool->started == n - 1)
        return 0;
    tc_pool_free(pool); /* stops the ones that started */
    return -1;
fail_go:
    pthread_cond_destroy(&pool->go);
fail_mu:
    pthread_mutex_destroy(&pool->mu);
fail_alloc:
    free(pool->threads);
    free(pool->args);
    pool->threads = NULL;
    pool->args = NULL;
    return -1;
}

void tc_pool_free(TcPool *pool)
{
    int i;
    if (pool->threads != NULL && pool->n > 1) {
        pthread_mutex_lock(&pool->mu);
        pool->stop = 1;
        pthread_cond_broadcast(&pool->go);
        pthread_mutex_unlock(&pool->mu);
        for (i = 0; i < pool->started; ++i)
            pthread_join(pool->threads[i], NULL);
        pthread_cond_destroy(&pool->done);
        pthread_cond_destroy(&pool->go);
        pthread_mutex_destroy(&pool->mu);
    }
    free(pool->threads);
    free(pool->args);
    pool->threads = NULL;
    pool->args = NULL;
    pool->n = 1;
    pool->started = 0;
}

void tc_pool_run(TcPool *pool, TcPoolTask task, void *data, int chunks)
{
    int c;
    if (pool->n <= 1) {
        for (c = 0; c < chunks; ++c)
            task(data, c, chunks, 0);
        return;
    }
    pthread_mutex_lock(&pool->mu);
    pool->task = task;
    pool->data = data;
    pool->chunks = chunks;
    pool->next = 0;
    pool->generation += 1;
    pthread_cond_broadcast(&pool->go);
    take_chunks(pool, 0);
    {
        struct timespec t0;
        int round = 0;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        while (pool->in_flight > 0 && poll_round(pool, &t0, &round)) {
        }
    }
    while (pool->in_flight > 0)
        pthread_cond_wait(&pool->done, &pool->mu);
    pthread_mutex_unlock(&pool->mu);
}
