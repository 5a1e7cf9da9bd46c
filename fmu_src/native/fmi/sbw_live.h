/*
 * The handles a native FMU has handed out and not taken back: its live instances (fmi2Instantiate
 * to fmi2FreeInstance) and its live FMU states (fmi2GetFMUstate or fmi2DeSerializeFMUstate to
 * fmi2FreeFMUstate). Every call checks its handle here, by its address only, before it reads
 * the handle's memory: a host that frees an instance twice, or uses, serializes or frees a state
 * it already freed, gets fmi2Error (or, for fmi2FreeInstance, nothing), and the FMU never reads
 * or writes freed memory. A magic number in the handle (poisoned on free) cannot do this alone:
 * reading it is already a use after free.
 *
 * The two lists are the FMU's only mutable globals, behind one lock (a pthread mutex; an SRW
 * lock on Windows): instances may live in different threads. Adding and removing allocate
 * nothing (the link is the first member of the handle's own block), so doStep stays free of
 * allocation; a lookup walks the live handles of its kind.
 */
#ifndef SBW_LIVE_H
#define SBW_LIVE_H

/* the first member of a live handle's block: its handle is the address of this link */
typedef struct sbw_live {
    struct sbw_live *next;
} sbw_live;

enum { SBW_LIVE_INSTANCES = 0, SBW_LIVE_STATES = 1 };

/* register a new handle of a kind (a block whose first member is `link`) */
void sbw_live_add(int kind, sbw_live *link);
/* 1 if `handle` is a live handle of the kind, else 0 (its memory is not read) */
int sbw_live_has(int kind, const void *handle);
/* unregister a handle before it is freed: 1 if it was live, 0 if not (then it must not be freed) */
int sbw_live_take(int kind, const void *handle);

#endif /* SBW_LIVE_H */
