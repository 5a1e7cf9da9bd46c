/*
 * FMU states of SbwTorqueEstimatorNative: in memory, a tagged copy of sbw_model; serialized,
 * a fixed, versioned, bounds-checked byte layout (sbw_state.c, docs/fmu-reference.md).
 */
#ifndef SBW_STATE_H
#define SBW_STATE_H

#include <stddef.h>

#include "sbw_model.h"

/* a new state (uninitialised model), or NULL if out of memory */
sbw_model *sbw_state_new(void);
/* the handle a host holds for a state */
void *sbw_state_handle(sbw_model *m);
/* the model of a handle, or NULL if it is not a live state of this FMU */
sbw_model *sbw_state_check(void *handle);
void sbw_state_free(void *handle);

/* the serialized size of a state, and its bytes (at least that many) */
size_t sbw_state_size(const sbw_model *m);
void sbw_state_write(const sbw_model *m, unsigned char *out);
/* read bytes into *m: 0, or -1 with the reason in `why` (m is then unspecified) */
int sbw_state_read(sbw_model *m, const unsigned char *bytes, size_t n, char *why, unsigned long nwhy);

/* the parameter checks of fmi2ExitInitializationMode (sbw_fmi2.c) */
int sbw_check_parameters(const sbw_params *p, char *why, unsigned long n);

#endif /* SBW_STATE_H */
