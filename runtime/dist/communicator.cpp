#include "runtime/dist/communicator.h"

#include <algorithm>
#include <climits>
#include <csignal>
#include <cstdio>
#include <unistd.h>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "common/error.h"

#ifdef LOOM_HAVE_MPI
#define OMPI_SKIP_MPICXX 1  // the C API only: no deprecated C++ bindings to link (libmpi_cxx)
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif

namespace loom::runtime::dist {

namespace {

const char* env(const char* name) {
  const char* v = std::getenv(name);
  return v != nullptr && *v != '\0' ? v : nullptr;
}

// The job's size as the launcher's environment gives it (0: not given).
[[maybe_unused]] long launched_size() {
  for (const char* name : {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "SLURM_NTASKS"})
    if (const char* v = env(name)) return std::strtol(v, nullptr, 10);
  return 0;
}

bool g_mpi_active = false;

// What a rank prints when the launcher stops it (SIGTERM, as mpirun does to the survivors when a
// rank dies, and Slurm on a cancelled or timed-out job): formatted before, written by the handler.
char g_term_message[256] = {0};

extern "C" void on_launcher_term(int sig) {
  const ssize_t n = ::write(STDERR_FILENO, g_term_message, std::strlen(g_term_message));
  (void)n;
  ::_exit(128 + sig);
}

}  // namespace

bool launched_by_mpi() {
  return env("OMPI_COMM_WORLD_RANK") != nullptr || env("PMIX_RANK") != nullptr || env("PMI_RANK") != nullptr;
}

bool built_with_mpi() {
#ifdef LOOM_HAVE_MPI
  return true;
#else
  return false;
#endif
}

const Communicator& Communicator::single() {
  static const Communicator one(0, 1, false);
  return one;
}

// world() before any MpiSession (tests, tools without main) is a job of one process.
Communicator& world_storage() {
  static Communicator w = Communicator::single();
  return w;
}

const Communicator& Communicator::world() { return world_storage(); }

void Communicator::ordered_sum(std::span<const float> mine, int shards_here, std::span<float> out) const {
  const std::size_t n = out.size();
  LOOM_CHECK(shards_here >= 1 && mine.size() == static_cast<std::size_t>(shards_here) * n,
             "ordered_sum: {} values for {} shards of {}", mine.size(), shards_here, n);
  const auto k = static_cast<std::size_t>(shards_here);
  // Left to right in shard order: acc = s_0; acc += s_1; ... (the same per element everywhere).
  auto sum_shards = [](std::span<const float> shards, std::size_t count, std::size_t len, std::size_t stride,
                       std::span<float> acc) {
    std::copy_n(shards.begin(), len, acc.begin());
    for (std::size_t s = 1; s < count; ++s) {
      const float* src = shards.data() + s * stride;
      for (std::size_t i = 0; i < len; ++i) acc[i] += src[i];
    }
  };
  if (!mpi_ || size_ == 1) {
    sum_shards(mine, k, n, n, out);
    return;
  }
#ifdef LOOM_HAVE_MPI
  const auto ranks = static_cast<std::size_t>(size_);
  LOOM_CHECK(n * k <= static_cast<std::size_t>(INT_MAX), "ordered_sum: {} x {} floats is past MPI's int counts", k, n);
  auto seg_lo = [&](std::size_t q) { return n * q / ranks; };
  // Buffers kept across calls (a step's gradients each time): fresh ones cost more than the
  // transfer, zero-filled page by page (measured: 4x slower training of the small U-Net).
  thread_local std::vector<float> send, recv, mine_sum;
  // Send: for each owner q, this rank's k shards' segment q, shard after shard.
  send.resize(k * n);
  std::vector<int>   send_counts(ranks), send_displs(ranks), recv_counts(ranks), recv_displs(ranks);
  std::size_t        at = 0;
  for (std::size_t q = 0; q < ranks; ++q) {
    const std::size_t lo = seg_lo(q), len = seg_lo(q + 1) - lo;
    send_displs[q] = static_cast<int>(at);
    for (std::size_t j = 0; j < k; ++j, at += len) std::copy_n(mine.begin() + static_cast<std::ptrdiff_t>(j * n + lo), len, send.begin() + static_cast<std::ptrdiff_t>(at));
    send_counts[q] = static_cast<int>(k * len);
  }
  // Receive: every rank's k shards of my segment, in rank order, so shard s = p k + j is block s.
  const auto        me  = static_cast<std::size_t>(rank_);
  const std::size_t mlo = seg_lo(me), mlen = seg_lo(me + 1) - mlo;
  recv.resize(ranks * k * mlen);
  for (std::size_t p = 0; p < ranks; ++p) {
    recv_counts[p] = static_cast<int>(k * mlen);
    recv_displs[p] = static_cast<int>(p * k * mlen);
  }
  MPI_Alltoallv(send.data(), send_counts.data(), send_displs.data(), MPI_FLOAT, recv.data(), recv_counts.data(),
                recv_displs.data(), MPI_FLOAT, MPI_COMM_WORLD);
  mine_sum.resize(mlen);
  if (mlen > 0) sum_shards(recv, ranks * k, mlen, mlen, mine_sum);
  // Every owner's summed segment to every rank.
  std::vector<int> counts(ranks), displs(ranks);
  for (std::size_t q = 0; q < ranks; ++q) {
    displs[q] = static_cast<int>(seg_lo(q));
    counts[q] = static_cast<int>(seg_lo(q + 1) - seg_lo(q));
  }
  MPI_Allgatherv(mine_sum.data(), static_cast<int>(mlen), MPI_FLOAT, out.data(), counts.data(), displs.data(), MPI_FLOAT,
                 MPI_COMM_WORLD);
#endif
}

void Communicator::all_gather(std::span<const std::byte> mine, std::span<std::byte> all) const {
  LOOM_CHECK(all.size() == mine.size() * static_cast<std::size_t>(size_), "all_gather: {} bytes for {} ranks of {}",
             all.size(), size_, mine.size());
  if (!mpi_ || size_ == 1) {
    std::copy(mine.begin(), mine.end(), all.begin());
    return;
  }
#ifdef LOOM_HAVE_MPI
  LOOM_CHECK(mine.size() <= static_cast<std::size_t>(INT_MAX), "all_gather: {} bytes", mine.size());
  MPI_Allgather(mine.data(), static_cast<int>(mine.size()), MPI_BYTE, all.data(), static_cast<int>(mine.size()),
                MPI_BYTE, MPI_COMM_WORLD);
#endif
}

std::vector<std::string> Communicator::all_gather_bytes(const std::string& mine) const {
  if (!mpi_ || size_ == 1) return {mine};
  std::vector<std::string> out(static_cast<std::size_t>(size_));
#ifdef LOOM_HAVE_MPI
  const std::uint64_t        n = mine.size();
  std::vector<std::uint64_t> sizes(static_cast<std::size_t>(size_));
  all_gather(std::as_bytes(std::span(&n, 1)), std::as_writable_bytes(std::span(sizes)));
  std::vector<int> counts(sizes.size()), displs(sizes.size());
  std::size_t      total = 0;
  for (std::size_t r = 0; r < sizes.size(); ++r) {
    LOOM_CHECK(total + sizes[r] <= static_cast<std::size_t>(INT_MAX), "all_gather_bytes: {} bytes", total + sizes[r]);
    displs[r] = static_cast<int>(total);
    counts[r] = static_cast<int>(sizes[r]);
    total += sizes[r];
  }
  std::string all(total, '\0');
  MPI_Allgatherv(mine.data(), static_cast<int>(n), MPI_BYTE, all.data(), counts.data(), displs.data(), MPI_BYTE,
                 MPI_COMM_WORLD);
  for (std::size_t r = 0; r < sizes.size(); ++r) out[r] = all.substr(static_cast<std::size_t>(displs[r]), sizes[r]);
#endif
  return out;
}

void Communicator::barrier() const {
#ifdef LOOM_HAVE_MPI
  if (mpi_ && size_ > 1) MPI_Barrier(MPI_COMM_WORLD);
#endif
}

MpiSession::MpiSession([[maybe_unused]] int* argc, [[maybe_unused]] char*** argv) {
  if (!launched_by_mpi()) return;
#ifdef LOOM_HAVE_MPI
  int provided = 0;
  MPI_Init_thread(argc, argv, MPI_THREAD_FUNNELED, &provided);  // only the main thread calls MPI
  int rank = 0, size = 1;
  MPI_Comm_rank(MPI_COMM_WORLD, &rank);
  MPI_Comm_size(MPI_COMM_WORLD, &size);
  world_storage() = Communicator(rank, size, true);
  g_mpi_active    = true;
  if (size > 1) {
    std::snprintf(g_term_message, sizeof g_term_message,
                  "\nloom: rank %d of %d stopped by its launcher (SIGTERM): another rank failed or the job was "
                  "cancelled; rerun with --resume to continue from the last checkpoint\n",
                  rank, size);
    std::signal(SIGTERM, on_launcher_term);
  }
#else
  if (launched_size() != 1)
    fail("this process was started by an MPI launcher, but this loom was built without MPI: install Open MPI "
         "(libopenmpi-dev openmpi-bin) and rebuild, or run loom without mpirun");
#endif
}

MpiSession::~MpiSession() {
#ifdef LOOM_HAVE_MPI
  if (g_mpi_active) {
    MPI_Finalize();
    g_mpi_active = false;
  }
#endif
}

void MpiSession::abort_job([[maybe_unused]] int code) {
#ifdef LOOM_HAVE_MPI
  if (g_mpi_active && world_storage().size() > 1) MPI_Abort(MPI_COMM_WORLD, code);
#endif
}

}  // namespace loom::runtime::dist
