/* A small thread pool per controller (no global state): n - 1 worker threads that wait on a
 * condition variable; tc_pool_run has every thread, the caller included, take the chunks of a
 * task one at a time (a counter under the mutex) and returns when all are done. A chunk's work
 * is fixed by its index, not by the thread that takes it, so a task that writes disjoint
 * outputs per chunk gives the same bits for any number of threads; taking chunks as they come,
 * and waiting only for the chunks in flight (not for every worker to have woken), keeps a thread
 * that the machine deschedules from holding the others up: on a core another process holds, a
 * worker may wake a time slice late, and then finds nothing left to take. */
#include <stdlib.h>

#include "tc_internal.h"

typedef struct {
    TcPool *pool;
    int part;
} TcPoolArg;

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
    while (pool->in_flight > 0)
        pthread_cond_wait(&pool->done, &pool->mu);
    pthread_mutex_unlock(&pool->mu);
}
