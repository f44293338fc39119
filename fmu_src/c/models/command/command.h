/* command.h: the model data of the native PitchCommand (command.c). */
#ifndef RACFMU_COMMAND_H
#define RACFMU_COMMAND_H

typedef struct {
    int signal;
    double amplitude, omega, t0, width, offset;
} ModelConfig;

typedef struct {
    double t;
} ModelState;

#endif
