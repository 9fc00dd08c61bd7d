// Splitting a kernel's work between the calling thread and XLA's intra-op thread pool, for the
// native kernels of riskmarl (dense_kernels.cc, noise_kernels.cc).
#pragma once

#include <immintrin.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>

#include "xla/ffi/api/ffi.h"

namespace riskmarl {

struct Tasks {
  std::atomic<int64_t> next{0};
  std::atomic<int64_t> done{0};
  int64_t count = 0;
  const std::function<void(int64_t)>* body = nullptr;
};

inline void drain(Tasks* t) {
  for (int64_t i; (i = t->next.fetch_add(1, std::memory_order_relaxed)) < t->count;) {
    (*t->body)(i);
    t->done.fetch_add(1, std::memory_order_release);
  }
}

// Runs body(0..count-1) on this thread and the pool's. Helpers claim tasks one at a time, so
// the caller never waits on a helper that has not started (it would take the task itself);
// a helper that starts after the call returned finds nothing left and touches nothing else.
inline void parallel_for(xla::ffi::ThreadPool& pool, int64_t count, const std::function<void(int64_t)>& body) {
  auto tasks = std::make_shared<Tasks>();
  tasks->count = count;
  tasks->body = &body;
  const int64_t helpers = std::min<int64_t>(pool.num_threads(), count) - 1;
  for (int64_t h = 0; h < helpers; ++h) pool.Schedule([tasks] { drain(tasks.get()); });
  drain(tasks.get());
  while (tasks->done.load(std::memory_order_acquire) < count) _mm_pause();
}

}  // namespace riskmarl
