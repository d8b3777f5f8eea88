// The processes of a job and the few collectives loom's data-parallel runs need (issue 27). A job
// is one process unless the CLI was launched by an MPI launcher (`mpirun -np N`, `srun`), and loom
// was built with Open MPI; then it is the N ranks of MPI_COMM_WORLD.
//
// Every collective is deterministic by construction: no MPI_Allreduce (whose summation order
// depends on the library's algorithm choice and the message size), only data movement, with the
// arithmetic done here in a fixed order. So a sum over ranks is bit-identical to the same
// contributions summed in one process, whatever the rank count:
//
//   // rank r holds shards [r k, (r + 1) k) of S = N k gradient shards, each n floats:
//   comm.ordered_sum(my_k_shards, k, out);   // out = ((s_0 + s_1) + s_2) + ... + s_{S-1}
//
// ordered_sum is a reduce-scatter by segments then an all-gather: rank r owns the r-th N-th of the
// vector and sums every shard's part of it in shard order. With one shard per rank each rank sends
// and receives 2 n (N - 1) / N floats, the volume of a ring all-reduce, not of a gather to one rank.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace loom::runtime::dist {

class Communicator {
 public:
  // The job this process belongs to: MPI_COMM_WORLD when MpiSession initialized MPI, else a job of
  // one process.
  static const Communicator& world();
  // A job of one process (for tests and single-process callers).
  static const Communicator& single();

  int  rank() const { return rank_; }
  int  size() const { return size_; }
  bool distributed() const { return size_ > 1; }

  // out[i] = sum over shards s = 0..S-1 (S = size() * shards_here) of shard s's element i, added
  // left to right in shard order; this rank's shards are [rank * shards_here, (rank + 1) *
  // shards_here), stored one after another in `mine` (shards_here x out.size() floats). Every rank
  // gets the same out.
  void ordered_sum(std::span<const float> mine, int shards_here, std::span<float> out) const;
  // all = every rank's `mine` (the same size on every rank) in rank order.
  void all_gather(std::span<const std::byte> mine, std::span<std::byte> all) const;
  // Every rank's bytes, any size each, in rank order.
  std::vector<std::string> all_gather_bytes(const std::string& mine) const;
  void barrier() const;

 private:
  Communicator(int rank, int size, bool mpi) : rank_(rank), size_(size), mpi_(mpi) {}
  friend class MpiSession;

  int  rank_ = 0;
  int  size_ = 1;
  bool mpi_  = false;
};

// MPI for the lifetime of the CLI's main(): initialized only when an MPI launcher started the
// process (its environment names a rank), so a plain `loom ...` never touches MPI. Finalized on
// destruction. A launched process in a build without MPI is refused with a message naming the fix.
class MpiSession {
 public:
  MpiSession(int* argc, char*** argv);
  ~MpiSession();
  MpiSession(const MpiSession&)            = delete;
  MpiSession& operator=(const MpiSession&) = delete;

  // Ends every rank of the job (after a fatal error on this one), so no rank waits forever in a
  // collective. Returns only when MPI is not running.
  static void abort_job(int code);
};

// Whether an MPI launcher started this process: its environment names a rank (Open MPI's
// OMPI_COMM_WORLD_RANK, PMIx's PMIX_RANK as Slurm's `srun --mpi=pmix` sets, MPICH's PMI_RANK).
bool launched_by_mpi();

// Whether this build can run across processes.
bool built_with_mpi();

// Rank `rank` of `ranks`' contiguous share of `items` (first, count): shares differ by at most one.
struct Share {
  std::size_t first = 0, count = 0;
};
inline Share share_of(std::size_t items, int rank, int ranks) {
  const auto r = static_cast<std::size_t>(rank), n = static_cast<std::size_t>(ranks);
  return {items * r / n, items * (r + 1) / n - items * r / n};
}

}  // namespace loom::runtime::dist
