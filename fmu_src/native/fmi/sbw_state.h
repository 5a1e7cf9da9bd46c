/*
 * FMU states of a native FMU: in memory, a tagged copy of the instance's status and model data;
 * serialized, a fixed, versioned, bounds-checked byte layout (sbw_state.c,
 * docs/native-fmu.md).
 */
#ifndef SBW_STATE_H
#define SBW_STATE_H

#include <stddef.h>

#include "sbw_fmu.h"
#include "sbw_live.h"

/* The states of FMI 2.0's co-simulation state chart the FMU can be in (never stepInProgress:
 * doStep returns after the step). The numbers are those of the serialized state. */
enum {
    SBW_INSTANTIATED = 0,
    SBW_INITIALIZATION = 1,
    SBW_STEP_COMPLETE = 2,
    SBW_STEP_FAILED = 3,
    SBW_TERMINATED = 4,
    SBW_ERROR = 5,
    SBW_N_STATES = 6
};

/* What an FMU state holds: the instance's FMI status, then (at sbw_data) the model's data,
 * SBW_MODEL.size bytes. The instance keeps its own values in the same layout. */
typedef struct {
    sbw_live link;          /* first: a state's handle is its address in the registry of live states */
    unsigned magic;         /* HANDLE_MAGIC in a live state (sbw_state.c), 0 in an instance's copy */
    const sbw_model *model; /* the model it belongs to: a state of another FMU is refused */
    int state;              /* one of the SBW_* states above */
    int initialized;        /* exitInitializationMode has built the model */
    double time;            /* the end of the last step */
    char error[SBW_MAX_ERROR]; /* the call that put the instance in the state error ("" if none) */
} sbw_snapshot;

/* the bytes of a snapshot with its data, and its data */
size_t sbw_snapshot_bytes(void);
void *sbw_data(sbw_snapshot *s);
const void *sbw_const_data(const sbw_snapshot *s);
/* copy the status and the data of src into dst (not the tag) */
void sbw_snapshot_copy(sbw_snapshot *dst, const sbw_snapshot *src);

/* a new state (zeroed, registered live), or NULL if out of memory */
sbw_snapshot *sbw_state_new(void);
/* the state of a handle, or NULL if it is not a live state of this FMU (a freed one is found
 * missing from the registry of live states without reading its memory) */
sbw_snapshot *sbw_state_check(void *handle);
/* free a live state; anything else is left alone */
void sbw_state_free(void *handle);

/* the serialized size of a state, and its bytes (at least that many) */
size_t sbw_state_size(const sbw_snapshot *s);
void sbw_state_write(const sbw_snapshot *s, unsigned char *out);
/* read bytes into *s (a state from sbw_state_new): 0, or -1 with the reason in `why` (s is then
 * unspecified) */
int sbw_state_read(sbw_snapshot *s, const unsigned char *bytes, size_t n, char *why, size_t nwhy);

/* the parameter checks of fmi2ExitInitializationMode (sbw_fmi2.c): the table's ranges and
 * choices, and the model's check, group by group; 0, or -1 with the ParameterError's text */
int sbw_check_parameters(const void *data, char *why, size_t n);

#endif /* SBW_STATE_H */
