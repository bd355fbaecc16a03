// Power-cut injection over a weight upload on the simulated flash (powercut.cpp).
#pragma once

int run_powercut(int argc, char** argv);
int run_slots(int argc, char** argv);  // a model stored without the model check, then damaged
int run_powercut_params(int argc, char** argv);  // a power cut at every flash write of a parameter save
