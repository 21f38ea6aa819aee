/* LD_PRELOAD shim for benchmarks/bench_train_speed.py --pool_threads N.
 *
 * XLA sizes its CPU intra-op thread pool from the schedulable CPUs that
 * sched_getaffinity reports. On a 2-core machine the pool has 2 threads, and
 * the baseline commit's training step (two batched LAPACK SVD custom calls,
 * each waiting on sub-tasks queued on that same pool) deadlocks: both threads
 * wait and nobody runs the sub-tasks. This shim adds CPUs 0..N-1 to the mask
 * it returns when DFMJAX_POOL_THREADS=N is set, so the pool gets N threads.
 * The kernel still runs every thread on the real cores. Built with `cc` by
 * the benchmark into its temporary directory; never used by dfmjax itself.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <sched.h>
#include <stdlib.h>

int sched_getaffinity(pid_t pid, size_t size, cpu_set_t *mask) {
    static int (*real)(pid_t, size_t, cpu_set_t *) = 0;
    if (!real) real = (int (*)(pid_t, size_t, cpu_set_t *))dlsym(RTLD_NEXT, "sched_getaffinity");
    int r = real(pid, size, mask);
    const char *s = getenv("DFMJAX_POOL_THREADS");
    if (r == 0 && s) {
        int n = atoi(s);
        for (int i = 0; i < n && i < (int)(8 * size); i++) CPU_SET_S(i, size, mask);
    }
    return r;
}
