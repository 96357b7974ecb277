// The compiled Crocoddyl peer of `comanip bench mpc`: reads sampled MPC problems, solves each
// with Crocoddyl's SolverFDDP over WholeBodyActionModel nodes, writes the results.
//
//   croc_mpc_driver PROBLEMS RESULTS
//
// PROBLEMS (named arrays, see named_arrays.hpp; written by bench/mpc_crocoddyl_cpp.py):
//   meta/count, meta/tolerance, meta/max_iterations, robot/..., p<i>/x0, p<i>/X0, p<i>/U0,
//   p<i>/terms, p<i>/t<j>/..., p<i>/checks, p<i>/check<c>/{X,U}
// RESULTS, per problem i:
//   p<i>/stats   [solve wall ms, solve CPU ms, iterations, converged, cost]
//   p<i>/X, p<i>/U                 the solver's trajectory
//   p<i>/check<c>/{cost,lx,lxx,lu,luu,A,B}  the models at each check trajectory (the warm start
//                                  and perturbed ones), for the sameness check
//
// Only the solve() call is timed: building the models and the checks are outside the clocks.
#include <chrono>
#include <ctime>
#include <exception>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include <crocoddyl/core/optctrl/shooting.hpp>
#include <crocoddyl/core/solvers/fddp.hpp>

#include "named_arrays.hpp"
#include "whole_body_action.hpp"

namespace cb = comanip_bench;

namespace {

double cpu_ms() {
  timespec ts;
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return 1e3 * static_cast<double>(ts.tv_sec) + 1e-6 * static_cast<double>(ts.tv_nsec);
}

std::vector<double> flatten(const std::vector<Eigen::VectorXd>& vs) {
  std::vector<double> out;
  for (const auto& v : vs) out.insert(out.end(), v.data(), v.data() + v.size());
  return out;
}

// Row-major (rows, cols) of each matrix, stacked.
void append_rows(std::vector<double>& out, const Eigen::MatrixXd& m) {
  for (Eigen::Index r = 0; r < m.rows(); ++r)
    for (Eigen::Index c = 0; c < m.cols(); ++c) out.push_back(m(r, c));
}

std::shared_ptr<crocoddyl::ShootingProblem> make_problem(
    const std::shared_ptr<const cb::RobotGeometry>& robot,
    const std::shared_ptr<const cb::HorizonSpec>& spec) {
  std::vector<std::shared_ptr<crocoddyl::ActionModelAbstract>> running;
  for (int k = 0; k < robot->N; ++k) {
    running.push_back(std::make_shared<cb::WholeBodyActionModel>(robot, spec, k));
  }
  auto terminal = std::make_shared<cb::WholeBodyActionModel>(robot, spec, robot->N);
  auto problem = std::make_shared<crocoddyl::ShootingProblem>(spec->x0, running, terminal);
  problem->set_nthreads(1);
  return problem;
}

std::vector<Eigen::VectorXd> rows(const cb::NamedArray& a, int n, int width) {
  std::vector<Eigen::VectorXd> out;
  for (int k = 0; k < n; ++k) {
    out.push_back(Eigen::Map<const Eigen::VectorXd>(a.data.data() + k * width, width));
  }
  return out;
}

// The cost and LQ model of every node at (xs, us), written under p.
void check_at(const std::string& p, crocoddyl::ShootingProblem& problem,
              const std::vector<Eigen::VectorXd>& xs, const std::vector<Eigen::VectorXd>& us,
              const cb::RobotGeometry& g, cb::NamedArrays& out) {
  const double cost = problem.calc(xs, us);
  problem.calcDiff(xs, us);
  const std::size_t N = static_cast<std::size_t>(g.N), nx = static_cast<std::size_t>(g.nx),
                    nu = static_cast<std::size_t>(g.nu);
  std::vector<double> lx, lxx, lu, luu, A, B;
  for (std::size_t k = 0; k < N; ++k) {
    const auto& d = problem.get_runningDatas()[k];
    lx.insert(lx.end(), d->Lx.data(), d->Lx.data() + nx);
    append_rows(lxx, d->Lxx);
    lu.insert(lu.end(), d->Lu.data(), d->Lu.data() + nu);
    append_rows(luu, d->Luu);
    append_rows(A, d->Fx);
    append_rows(B, d->Fu);
  }
  const auto& dT = problem.get_terminalData();
  lx.insert(lx.end(), dT->Lx.data(), dT->Lx.data() + nx);
  append_rows(lxx, dT->Lxx);
  out.put(p + "cost", {1}, {cost});
  out.put(p + "lx", {N + 1, nx}, lx);
  out.put(p + "lxx", {N + 1, nx, nx}, lxx);
  out.put(p + "lu", {N, nu}, lu);
  out.put(p + "luu", {N, nu, nu}, luu);
  out.put(p + "A", {N, nx, nx}, A);
  out.put(p + "B", {N, nx, nu}, B);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: " << argv[0] << " PROBLEMS RESULTS" << std::endl;
    return 2;
  }
  try {
    const cb::NamedArrays in = cb::NamedArrays::read(argv[1]);
    auto robot = std::make_shared<const cb::RobotGeometry>(cb::RobotGeometry::read(in));
    const int count = static_cast<int>(in.scalar("meta/count"));
    const double tolerance = in.scalar("meta/tolerance");
    const std::size_t max_iterations = static_cast<std::size_t>(in.scalar("meta/max_iterations"));
    cb::NamedArrays out;
    for (int i = 0; i < count; ++i) {
      const std::string p = "p" + std::to_string(i) + "/";
      auto spec = std::make_shared<const cb::HorizonSpec>(cb::HorizonSpec::read(in, p, *robot));
      const std::vector<Eigen::VectorXd> xs = rows(in.get(p + "X0"), robot->N + 1, robot->nx);
      const std::vector<Eigen::VectorXd> us = rows(in.get(p + "U0"), robot->N, robot->nu);

      auto check = make_problem(robot, spec);
      const int checks = static_cast<int>(in.scalar(p + "checks"));
      for (int c = 0; c < checks; ++c) {
        const std::string q = p + "check" + std::to_string(c) + "/";
        check_at(q, *check, rows(in.get(q + "X"), robot->N + 1, robot->nx),
                 rows(in.get(q + "U"), robot->N, robot->nu), *robot, out);
      }

      auto problem = make_problem(robot, spec);
      crocoddyl::SolverFDDP solver(problem);
      solver.set_th_stop(tolerance);
      const auto start = std::chrono::steady_clock::now();
      const double cstart = cpu_ms();
      const bool converged = solver.solve(xs, us, max_iterations, true);
      const double cpu = cpu_ms() - cstart;
      const double wall =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start)
              .count();
      out.put(p + "stats", {5},
              {wall, cpu, static_cast<double>(solver.get_iter()), converged ? 1.0 : 0.0,
               solver.get_cost()});
      out.put(p + "X", {static_cast<std::size_t>(robot->N + 1), static_cast<std::size_t>(robot->nx)},
              flatten(solver.get_xs()));
      out.put(p + "U", {static_cast<std::size_t>(robot->N), static_cast<std::size_t>(robot->nu)},
              flatten(solver.get_us()));
    }
    out.write(argv[2]);
  } catch (const std::exception& e) {
    std::cerr << "croc_mpc_driver: " << e.what() << std::endl;
    return 1;
  }
  return 0;
}
