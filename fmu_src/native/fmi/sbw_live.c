/*
 * The registry of live handles: see sbw_live.h.
 */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 200112L /* pthread_mutex_* under -std=c99 */
#endif

#include "sbw_live.h"

#include <stddef.h>

#if defined(_WIN32)
#include <windows.h>
static SRWLOCK LIVE_LOCK = SRWLOCK_INIT;
#define LOCK() AcquireSRWLockExclusive(&LIVE_LOCK)
#define UNLOCK() ReleaseSRWLockExclusive(&LIVE_LOCK)
#else
#include <pthread.h>
static pthread_mutex_t LIVE_LOCK = PTHREAD_MUTEX_INITIALIZER;
#define LOCK() pthread_mutex_lock(&LIVE_LOCK)
#define UNLOCK() pthread_mutex_unlock(&LIVE_LOCK)
#endif

/* the live handles of each kind, newest first */
static sbw_live *LIVE[2];

void sbw_live_add(int kind, sbw_live *link) {
    LOCK();
    link->next = LIVE[kind];
    LIVE[kind] = link;
    UNLOCK();
}

int sbw_live_has(int kind, const void *handle) {
    const sbw_live *l;
    if (handle == NULL || (kind != SBW_LIVE_INSTANCES && kind != SBW_LIVE_STATES)) return 0;
    LOCK();
    for (l = LIVE[kind]; l != NULL && (const void *)l != handle; l = l->next) continue;
    UNLOCK();
    return l != NULL;
}

int sbw_live_take(int kind, const void *handle) {
    sbw_live **at;
    int found;
    if (handle == NULL || (kind != SBW_LIVE_INSTANCES && kind != SBW_LIVE_STATES)) return 0;
    LOCK();
    for (at = &LIVE[kind]; *at != NULL && (const void *)*at != handle; at = &(*at)->next) continue;
    found = *at != NULL;
    if (found) *at = (*at)->next;
    UNLOCK();
    return found;
}
