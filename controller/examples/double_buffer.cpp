// double_buffer: the integration pattern of docs/artifact.md, run against a real artifact.
//
//   exo_double_buffer ARTIFACT_DIR --subtask-index I --context X Y Z [X Y Z] --arm U F
//                     --q-start Q1..Q5 [--seconds S] [--replan-ms M] [--stack-kib K]
//
// A simulated 1 kHz control loop (absolute deadlines, clock_nanosleep) streams the current
// trajectory; a planning thread (its own stack of K KiB, default 256: plan() keeps its buffers in
// the thread's exo::Workspace, not on the stack)
// replans every M ms from the state the loop last commanded (q, qd), and hands the new plan to
// the loop through a double buffer. The loop never waits on the planner: it only reads an atomic
// flag and, when a new plan is ready, swaps two indices; it never locks, allocates or calls
// the planner. A plan made from the state at tick k is entered at its sample (now - k), so the
// command stays continuous. Prints one summary line:
//
//   ticks=... replans=... swaps=... loop_body_us_max=... late_ticks=... max_lateness_us=...
//   max_jump_rad=... max_jump_rad_s=... plan_us_median=... plan_us_max=... loop_waits=0
//
// loop_waits counts ticks at which the loop had no command to send (it is 0 by construction
// once the first plan exists; the first plan is made before the loop starts). Exit code 0, or
// the exo::Status of a failed open/plan.

#include "exo_planner.h"

#include <pthread.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

namespace {

struct Slot {
  std::vector<double> q, qd;  // capacity reserved once; n_valid x 5
  std::int64_t n_valid = 0;
  std::int64_t origin_tick = 0;  // the loop tick whose state the plan starts from
};

struct Shared {
  exo::Planner* planner = nullptr;
  exo::Request request;
  Slot slots[2];
  std::atomic<int> front{0};         // the slot the loop reads; only the loop changes it
  std::atomic<bool> pending{false};  // the back slot holds a new plan the loop has not taken
  std::atomic<bool> stop{false};
  // The loop publishes the state it last commanded (seqlock: odd while writing).
  std::atomic<std::uint64_t> state_seq{0};
  double state_q[exo::kJoints] = {}, state_qd[exo::kJoints] = {};
  std::atomic<std::int64_t> state_tick{0};
  int replan_ms = 50;
  std::vector<double> plan_us;
  long long refused = 0;
  exo::Status failure = exo::Status::kOk;
};

void* planning_thread(void* arg) {
  auto* sh = static_cast<Shared*>(arg);
  exo::Workspace ws(*sh->planner);  // this thread's buffers, once
  exo::Trajectory traj;
  traj.reserve(*sh->planner);
  std::string error;
  while (!sh->stop.load(std::memory_order_acquire)) {
    struct timespec pause = {0, sh->replan_ms * 1000000L};
    nanosleep(&pause, nullptr);
    if (sh->pending.load(std::memory_order_acquire)) continue;  // the loop has not taken it yet
    exo::Request req = sh->request;
    std::int64_t tick;
    while (true) {  // a consistent copy of the loop's state
      std::uint64_t a = sh->state_seq.load(std::memory_order_acquire);
      if (a & 1) continue;
      for (int j = 0; j < exo::kJoints; ++j) {
        req.q_start[j] = sh->state_q[j];
        req.qd_start[j] = sh->state_qd[j];
      }
      tick = sh->state_tick.load(std::memory_order_relaxed);
      std::atomic_thread_fence(std::memory_order_acquire);
      if (sh->state_seq.load(std::memory_order_relaxed) == a) break;
    }
    auto t0 = std::chrono::steady_clock::now();
    exo::Status s = sh->planner->plan(req, &ws, &traj, &error);
    auto t1 = std::chrono::steady_clock::now();
    sh->plan_us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
    if (s == exo::Status::kRefused) {
      ++sh->refused;  // keep streaming the current plan; a real controller reports this
      continue;
    }
    if (s != exo::Status::kOk) {
      sh->failure = s;
      std::cerr << "double_buffer: plan: " << error << "\n";
      sh->stop.store(true);
      break;
    }
    Slot& back = sh->slots[1 - sh->front.load(std::memory_order_acquire)];
    back.q.assign(traj.q.begin(), traj.q.end());
    back.qd.assign(traj.qd.begin(), traj.qd.end());
    back.n_valid = traj.n_valid;
    back.origin_tick = tick;
    sh->pending.store(true, std::memory_order_release);
  }
  return nullptr;
}

double arg_number(char** argv, int& i, int argc) {
  if (i + 1 >= argc) {
    std::cerr << "double_buffer: missing value for " << argv[i] << "\n";
    std::exit(2);
  }
  char* end = nullptr;
  double v = std::strtod(argv[++i], &end);
  if (*end != '\0') {
    std::cerr << "double_buffer: bad number '" << argv[i] << "'\n";
    std::exit(2);
  }
  return v;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) {
    std::cerr << "usage: exo_double_buffer ARTIFACT_DIR --subtask-index I --context ... --arm U F "
                 "--q-start Q1..Q5 [--seconds S] [--replan-ms M] [--stack-kib K]\n";
    return 2;
  }
  Shared sh;
  double seconds = 2.0;
  std::size_t stack_kib = 256;
  std::vector<double> ctx;
  for (int i = 2; i < argc; ++i) {
    const std::string opt = argv[i];
    if (opt == "--subtask-index") sh.request.subtask_index = static_cast<long long>(arg_number(argv, i, argc));
    else if (opt == "--seconds") seconds = arg_number(argv, i, argc);
    else if (opt == "--replan-ms") sh.replan_ms = static_cast<int>(arg_number(argv, i, argc));
    else if (opt == "--stack-kib") stack_kib = static_cast<std::size_t>(arg_number(argv, i, argc));
    else if (opt == "--context") while (i + 1 < argc && std::string(argv[i + 1]).rfind("--", 0) != 0) ctx.push_back(arg_number(argv, i, argc));
    else if (opt == "--arm") for (int k = 0; k < 2; ++k) sh.request.arm_lengths[k] = arg_number(argv, i, argc);
    else if (opt == "--q-start") for (int k = 0; k < 5; ++k) sh.request.q_start[k] = arg_number(argv, i, argc);
    else {
      std::cerr << "double_buffer: unknown option " << opt << "\n";
      return 2;
    }
  }
  for (std::size_t k = 0; k < ctx.size() && k < 6; ++k) sh.request.context[k] = ctx[k];

  exo::Planner planner;
  std::string error;
  exo::Status s = planner.open(argv[1], &error);
  if (s != exo::Status::kOk) {
    std::cerr << "double_buffer: " << error << "\n";
    return static_cast<int>(s);
  }
  sh.planner = &planner;
  // The first plan, before the loop starts (from rest).
  exo::Workspace ws(planner);
  exo::Trajectory first;
  s = planner.plan(sh.request, &ws, &first, &error);
  if (s != exo::Status::kOk) {
    std::cerr << "double_buffer: first plan: " << error << "\n";
    return static_cast<int>(s);
  }
  const std::size_t cap = static_cast<std::size_t>(planner.t_max() * exo::kJoints);
  for (auto& slot : sh.slots) {
    slot.q.reserve(cap);
    slot.qd.reserve(cap);
  }
  sh.slots[0].q = first.q;
  sh.slots[0].qd = first.qd;
  sh.slots[0].n_valid = first.n_valid;
  sh.plan_us.reserve(100000);

  pthread_attr_t attr;
  pthread_attr_init(&attr);
  pthread_attr_setstacksize(&attr, stack_kib * 1024);
  pthread_t thread;
  if (pthread_create(&thread, &attr, planning_thread, &sh) != 0) {
    std::cerr << "double_buffer: cannot start the planning thread\n";
    return 1;
  }

  // ----- the 1 kHz loop: no locks, no allocation, no planner call ------------------------
  const long period_ns = static_cast<long>(std::llround(planner.dt_s() * 1e9));
  const std::int64_t ticks = static_cast<std::int64_t>(seconds / planner.dt_s());
  struct timespec next;
  clock_gettime(CLOCK_MONOTONIC, &next);
  std::int64_t swaps = 0, late = 0, waits = 0;
  double body_max_us = 0, lateness_max_us = 0, jump_q = 0, jump_qd = 0;
  double last_q[exo::kJoints] = {}, last_qd[exo::kJoints] = {};
  int front = 0;
  std::int64_t start_tick = 0;  // the tick at which the front plan's sample 0 applies
  for (std::int64_t tick = 0; tick < ticks; ++tick) {
    next.tv_nsec += period_ns;
    while (next.tv_nsec >= 1000000000L) {
      next.tv_nsec -= 1000000000L;
      ++next.tv_sec;
    }
    clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, nullptr);
    struct timespec woke;
    clock_gettime(CLOCK_MONOTONIC, &woke);
    const double lateness =
        (woke.tv_sec - next.tv_sec) * 1e6 + (woke.tv_nsec - next.tv_nsec) * 1e-3;
    lateness_max_us = std::max(lateness_max_us, lateness);
    if (lateness > 1000.0 * planner.dt_s() * 1e3 * 0.5) ++late;  // > half a period late
    auto b0 = std::chrono::steady_clock::now();
    bool swapped = false;
    if (sh.pending.load(std::memory_order_acquire)) {  // take the new plan: two stores
      front = 1 - front;
      sh.front.store(front, std::memory_order_release);
      start_tick = sh.slots[front].origin_tick;
      sh.pending.store(false, std::memory_order_release);
      ++swaps;
      swapped = true;
    }
    const Slot& cur = sh.slots[front];
    if (cur.n_valid <= 0) {
      ++waits;
      continue;
    }
    const std::int64_t k = std::min<std::int64_t>(tick - start_tick, cur.n_valid - 1);
    const double* q = &cur.q[static_cast<std::size_t>(k) * exo::kJoints];
    const double* qd = &cur.qd[static_cast<std::size_t>(k) * exo::kJoints];
    if (swapped && tick > 0) {  // the command's step at the swap vs the previous tick's
      for (int j = 0; j < exo::kJoints; ++j) {
        const double predicted = last_q[j] + last_qd[j] * planner.dt_s();
        jump_q = std::max(jump_q, std::abs(q[j] - predicted));
        jump_qd = std::max(jump_qd, std::abs(qd[j] - last_qd[j]));
      }
    }
    // "send" q, qd to the joint controllers; publish the commanded state for the planner
    sh.state_seq.fetch_add(1, std::memory_order_acq_rel);
    for (int j = 0; j < exo::kJoints; ++j) {
      sh.state_q[j] = last_q[j] = q[j];
      sh.state_qd[j] = last_qd[j] = qd[j];
    }
    sh.state_tick.store(tick, std::memory_order_relaxed);
    sh.state_seq.fetch_add(1, std::memory_order_release);
    auto b1 = std::chrono::steady_clock::now();
    body_max_us = std::max(body_max_us, std::chrono::duration<double, std::micro>(b1 - b0).count());
  }
  sh.stop.store(true, std::memory_order_release);
  pthread_join(thread, nullptr);
  if (sh.failure != exo::Status::kOk) return static_cast<int>(sh.failure);
  std::vector<double> us = sh.plan_us;
  std::sort(us.begin(), us.end());
  const double median = us.empty() ? 0.0 : us[us.size() / 2];
  const double worst = us.empty() ? 0.0 : us.back();
  std::printf("ticks=%lld replans=%zu refused=%lld swaps=%lld loop_body_us_max=%.2f late_ticks=%lld "
              "max_lateness_us=%.1f max_jump_rad=%.3g max_jump_rad_s=%.3g plan_us_median=%.1f "
              "plan_us_max=%.1f stack_kib=%zu loop_waits=%lld\n",
              static_cast<long long>(ticks), us.size(), sh.refused, static_cast<long long>(swaps),
              body_max_us, static_cast<long long>(late), lateness_max_us, jump_q, jump_qd, median,
              worst, stack_kib, static_cast<long long>(waits));
  return 0;
}
