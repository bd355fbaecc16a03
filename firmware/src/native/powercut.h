// Power-cut injection over a weight upload on the simulated flash (powercut.cpp).
#pragma once

int run_powercut(int argc, char** argv);
