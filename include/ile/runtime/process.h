#pragma once
#include <sys/types.h>

// What every ILE executable (ile, ile-ros) sets up first, and what it reads of a process.
namespace ile::runtime {

// The start of main, after the executable's .preinit_array ran bound_openmp_spinning (threads.h):
// restore_openmp_environment, configure_allocator, configure_numerics, and OpenCV's own log kept to errors (ILE
// reports unreadable images itself, naming where they were listed; OpenCV's warnings would repeat it).
void configure_process();

// CPU seconds (user + system) that process `pid` has used, from /proc/PID/stat.
double cpu_seconds_of(pid_t pid);

}  // namespace ile::runtime
