// Process policy for the threads of the numerical libraries the engine calls, for programs to set
// once in main(), before any other thread starts: the engine itself never changes process-wide
// settings.
#pragma once

namespace quadcloud {

// CHOLMOD's BLAS (OpenBLAS) to one thread, and OpenMP to one thread on the calling thread (libgomp
// keeps that setting per thread; threads started later use OMP_NUM_THREADS or its default). The
// engine's systems are at the output's resolution, where more BLAS threads did not lower the wall
// time and spun on the other core (measured, armadillo-100k: user + system CPU 3.9 s -> 2.8 s, wall
// unchanged), the core the server's other worker needs. Looked up at run time (dlsym): the system
// BLAS may be another implementation, and then nothing is set.
void limit_library_threads();

}  // namespace quadcloud
