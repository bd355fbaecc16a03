// Software-in-the-loop entry point of the native program.
#pragma once

int run_sitl(int argc, char** argv);
