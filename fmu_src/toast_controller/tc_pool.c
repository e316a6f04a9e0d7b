/* A small thread pool per controller (no global state): n - 1 worker threads that wait on a
 * condition variable; tc_pool_run hands every thread, the caller included, one part of a task
 * and returns when all parts are done. The parts are fixed by their index, not by which thread
 * comes first, so a task that writes disjoint outputs per part gives the same bits for any
 * number of threads. */
#include <stdlib.h>

#include "tc_internal.h"

typedef struct {
    TcPool *pool;
    int part;
} TcPoolArg;

static void *worker(void *p)
{
    const TcPoolArg *arg = (const TcPoolArg *)p;
    TcPool *pool = arg->pool;
    unsigned long seen = 0;
    for (;;) {
        TcPoolTask task;
        void *data;
        pthread_mutex_lock(&pool->mu);
        while (pool->generation == seen && !pool->stop)
            pthread_cond_wait(&pool->go, &pool->mu);
        if (pool->stop) {
            pthread_mutex_unlock(&pool->mu);
            return NULL;
        }
        seen = pool->generation;
        task = pool->task;
        data = pool->data;
        pthread_mutex_unlock(&pool->mu);
        task(data, arg->part, pool->n);
        pthread_mutex_lock(&pool->mu);
        if (--pool->pending == 0)
            pthread_cond_signal(&pool->done);
        pthread_mutex_unlock(&pool->mu);
    }
}

int tc_pool_init(TcPool *pool, int n)
{
    int i;
    pool->n = 1;
    pool->started = 0;
    pool->generation = 0;
    pool->pending = 0;
    pool->stop = 0;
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

void tc_pool_run(TcPool *pool, TcPoolTask task, void *data)
{
    if (pool->n <= 1) {
        task(data, 0, 1);
        return;
    }
    pthread_mutex_lock(&pool->mu);
    pool->task = task;
    pool->data = data;
    pool->pending = pool->n - 1;
    pool->generation += 1;
    pthread_cond_broadcast(&pool->go);
    pthread_mutex_unlock(&pool->mu);
    task(data, 0, pool->n);
    pthread_mutex_lock(&pool->mu);
    while (pool->pending > 0)
        pthread_cond_wait(&pool->done, &pool->mu);
    pthread_mutex_unlock(&pool->mu);
}
