// The whole-body OCP of comanip's MPC as a Crocoddyl action model, compiled.
//
// One WholeBodyActionModel per node of a bound HorizonProblem (agents/mpc/problem.py). It
// evaluates the same kinematic dynamics (agents/mpc/dynamics.py: planar velocity rotated by the
// mid-step yaw), the same kinematics (agents/mpc/kinematics.py and kernels.arm_kinematics: a
// planar base, a fixed mount, six revolute joints about their local z, a fixed tool frame,
// collision spheres on those frames) and the same named cost and barrier terms
// (agents/mpc/costs.py, constraints.py, kernels.py) with the same per-node weights, values,
// gradients and Gauss-Newton Hessians. The Python side writes every term of the problem with its
// parameters; a term it does not know is an error there, so both solvers minimise the same
// function.
#pragma once

#include <array>
#include <cmath>
#include <limits>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Dense>
#include <crocoddyl/core/action-base.hpp>
#include <crocoddyl/core/states/euclidean.hpp>

#include "named_arrays.hpp"

namespace comanip_bench {

using Eigen::Matrix3d;
using Eigen::MatrixXd;
using Eigen::Vector3d;
using Eigen::VectorXd;
typedef Eigen::Matrix<double, 6, Eigen::Dynamic> Matrix6Xd;
typedef Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor> MatrixXdRow;

// The relaxed log barrier of agents.mpc.constraints.RelaxedBarrier (kernels._barrier1).
struct Barrier {
  double mu = 0.1, delta = 1e-3, activation = std::numeric_limits<double>::infinity();

  void eval(double h, double& val, double& d1, double& d2) const {
    if (h >= activation) {
      val = d1 = d2 = 0.0;
      return;
    }
    if (h > delta) {
      val = -mu * std::log(h);
      d1 = -mu / h;
      d2 = mu / (h * h);
    } else {
      const double z = (h - 2.0 * delta) / delta;
      val = mu * (0.5 * z * z - 0.5 - std::log(delta));
      d1 = mu * z / delta;
      d2 = mu / (delta * delta);
    }
    if (std::isfinite(activation)) {
      const double da = -mu / activation;
      val -= -mu * std::log(activation) + da * (h - activation);
      d1 -= da;
    }
  }
};

inline Vector3d vec3(const NamedArray& a, std::size_t offset = 0) {
  return Vector3d(a[offset], a[offset + 1], a[offset + 2]);
}

inline Matrix3d mat3(const NamedArray& a, std::size_t offset = 0) {  // row-major (3, 3)
  Matrix3d m;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) m(r, c) = a[offset + 3 * r + c];
  return m;
}

inline VectorXd vecx(const NamedArray& a) {
  return Eigen::Map<const VectorXd>(a.data.data(), static_cast<Eigen::Index>(a.size()));
}

inline std::vector<int> ints(const NamedArray& a) {
  std::vector<int> out(a.size());
  for (std::size_t i = 0; i < a.size(); ++i) out[i] = static_cast<int>(a[i]);
  return out;
}

inline Barrier barrier_from(const NamedArray& a) {
  Barrier b;
  b.mu = a[0];
  b.delta = a[1];
  b.activation = a[2];
  return b;
}

// The robot and its discretisation: what agents.mpc.kinematics.HorizonKinematics reads from the
// description, and the dynamics' dimensions.
struct RobotGeometry {
  int nx = 9, nu = 9, nb = 3, N = 40;
  bool omni = true;
  double dt = 0.05;
  Matrix3d mount_rot, tool_rot;
  Vector3d mount_p, tool_p;
  std::array<Matrix3d, 6> joint_rot;
  std::array<Vector3d, 6> joint_p;
  std::vector<int> sphere_frame, sphere_n_joints;
  std::vector<Vector3d> sphere_centre;
  std::vector<double> sphere_radius;

  static RobotGeometry read(const NamedArrays& f) {
    RobotGeometry g;
    g.nx = static_cast<int>(f.scalar("robot/nx"));
    g.nu = static_cast<int>(f.scalar("robot/nu"));
    g.nb = static_cast<int>(f.scalar("robot/nb"));
    g.N = static_cast<int>(f.scalar("robot/N"));
    g.omni = f.scalar("robot/omni") != 0.0;
    g.dt = f.scalar("robot/dt");
    g.mount_rot = mat3(f.get("robot/mount_rot"));
    g.mount_p = vec3(f.get("robot/mount_p"));
    g.tool_rot = mat3(f.get("robot/tool_rot"));
    g.tool_p = vec3(f.get("robot/tool_p"));
    for (int i = 0; i < 6; ++i) {
      g.joint_rot[i] = mat3(f.get("robot/joint_rot"), 9 * i);
      g.joint_p[i] = vec3(f.get("robot/joint_p"), 3 * i);
    }
    g.sphere_frame = ints(f.get("robot/sphere_frame"));
    g.sphere_n_joints = ints(f.get("robot/sphere_n_joints"));
    const NamedArray& c = f.get("robot/sphere_centre");
    for (std::size_t s = 0; s < g.sphere_frame.size(); ++s) g.sphere_centre.push_back(vec3(c, 3 * s));
    const NamedArray& r = f.get("robot/sphere_radius");
    g.sphere_radius.assign(r.data.begin(), r.data.end());
    if (g.nx != 9 || g.nb + 6 != g.nu) {
      throw std::runtime_error("the compiled model needs a base and a six-joint arm (nx = 9)");
    }
    return g;
  }
};

// The kinematics of one configuration (kernels.arm_kinematics), shared by every term of a node.
struct Kinematics {
  Vector3d ee_p;
  Matrix3d ee_rot;
  Matrix6Xd ee_jac;
  std::vector<Vector3d> sphere_p, sphere_p_base;
  std::array<Vector3d, 6> joint_z, joint_o;
  double cy = 1.0, sy = 0.0;

  void compute(const RobotGeometry& g, const Eigen::Ref<const VectorXd>& q, bool jacobian) {
    std::array<Matrix3d, 9> Rf;
    std::array<Vector3d, 9> pf;
    Rf[0].setIdentity();
    pf[0].setZero();
    Rf[1] = g.mount_rot;
    pf[1] = g.mount_p;
    for (int i = 0; i < 6; ++i) {
      const double ct = std::cos(q[3 + i]), st = std::sin(q[3 + i]);
      pf[2 + i] = pf[1 + i] + Rf[1 + i] * g.joint_p[i];
      const Matrix3d T = Rf[1 + i] * g.joint_rot[i];
      Rf[2 + i].col(0) = ct * T.col(0) + st * T.col(1);
      Rf[2 + i].col(1) = -st * T.col(0) + ct * T.col(1);
      Rf[2 + i].col(2) = T.col(2);
      joint_z[i] = Rf[2 + i].col(2);
      joint_o[i] = pf[2 + i];
    }
    pf[8] = pf[7] + Rf[7] * g.tool_p;
    Rf[8] = Rf[7] * g.tool_rot;
    cy = std::cos(q[2]);
    sy = std::sin(q[2]);
    const std::size_t S = g.sphere_frame.size();
    sphere_p.resize(S);
    sphere_p_base.resize(S);
    for (std::size_t k = 0; k < S; ++k) {
      const int f = g.sphere_frame[k];
      const Vector3d pb = pf[f] + Rf[f] * g.sphere_centre[k];
      sphere_p_base[k] = pb;
      sphere_p[k] = Vector3d(cy * pb[0] - sy * pb[1] + q[0], sy * pb[0] + cy * pb[1] + q[1], pb[2]);
    }
    for (int c = 0; c < 3; ++c) {
      ee_rot(0, c) = cy * Rf[8](0, c) - sy * Rf[8](1, c);
      ee_rot(1, c) = sy * Rf[8](0, c) + cy * Rf[8](1, c);
      ee_rot(2, c) = Rf[8](2, c);
    }
    const double rx = cy * pf[8][0] - sy * pf[8][1];
    const double ry = sy * pf[8][0] + cy * pf[8][1];
    ee_p = Vector3d(rx + q[0], ry + q[1], pf[8][2]);
    if (!jacobian) return;
    ee_jac.setZero(6, g.nx);
    ee_jac(0, 0) = 1.0;
    ee_jac(1, 1) = 1.0;
    ee_jac(0, 2) = -ry;
    ee_jac(1, 2) = rx;
    ee_jac(5, 2) = 1.0;
    for (int i = 0; i < 6; ++i) {
      const Vector3d& z = joint_z[i];
      const Vector3d l = z.cross(pf[8] - joint_o[i]);
      ee_jac(0, 3 + i) = cy * l[0] - sy * l[1];
      ee_jac(1, 3 + i) = sy * l[0] + cy * l[1];
      ee_jac(2, 3 + i) = l[2];
      ee_jac(3, 3 + i) = cy * z[0] - sy * z[1];
      ee_jac(4, 3 + i) = sy * z[0] + cy * z[1];
      ee_jac(5, 3 + i) = z[2];
    }
  }
};

// What a term sees at one node, and where it adds its weighted value and derivatives.
struct NodeEval {
  const RobotGeometry& robot;
  int k;
  const Eigen::Ref<const VectorXd>& x;
  const Eigen::Ref<const VectorXd>& u;
  const Kinematics& kin;
  bool derivatives;
  VectorXd& g;  // scratch row (nx) for the barrier kernels
  double& cost;
  VectorXd& Lx;
  VectorXd& Lu;
  MatrixXd& Lxx;
  MatrixXd& Luu;
};

class Term {
 public:
  virtual ~Term() = default;
  // Adds the node's weighted value (and with derivatives, gradient and Gauss-Newton Hessian).
  virtual void add(const NodeEval& e, double w) const = 0;
  bool on_input = false;
  VectorXd node_weights;  // (N + 1,) for a state term, (N,) for an input term
};

// costs.EeTracking: 0.5 (w_p |p - p_ref|^2 + w_o |e_ore|^2), quaternion orientation error.
class EeTracking : public Term {
 public:
  Eigen::Matrix<double, 6, 1> w;
  std::vector<Vector3d> p_ref;
  std::vector<Matrix3d> rot_ref;

  void add(const NodeEval& e, double nw) const override {
    const Matrix3d E = e.kin.ee_rot * rot_ref[e.k].transpose();
    const Vector3d a(E(2, 1) - E(1, 2), E(0, 2) - E(2, 0), E(1, 0) - E(0, 1));
    const double tr = E.trace();
    const double s = std::sqrt(std::max(1.0 + tr, 1e-12));
    Eigen::Matrix<double, 6, 1> r;
    r.head<3>() = e.kin.ee_p - p_ref[e.k];
    r.tail<3>() = a / s;
    const Eigen::Matrix<double, 6, 1> wr = w.cwiseProduct(r);
    e.cost += nw * 0.5 * r.dot(wr);
    if (!e.derivatives) return;
    Matrix3d G = -E;
    G.diagonal().array() += tr;
    G /= s;
    G += a * a.transpose() / (2.0 * s * s * s);
    // Fixed sizes (nx = 9, RobotGeometry::read): small products without heap or GEMM.
    Eigen::Matrix<double, 6, 9> Jr;
    Jr.topRows<3>() = e.kin.ee_jac.topRows<3>();
    Jr.bottomRows<3>().noalias() = G * e.kin.ee_jac.bottomRows<3>();
    const Eigen::Matrix<double, 6, 9> WJ = w.asDiagonal() * Jr;
    const Eigen::Matrix<double, 9, 9> H = Jr.transpose().lazyProduct(WJ);
    e.Lx.noalias() += nw * Jr.transpose() * wr;
    e.Lxx += nw * H;
  }
};

// costs.BasePoseTracking: 0.5 (w_xy |xy - xy_ref|^2 + w_yaw (yaw - yaw_ref)^2).
class BaseTracking : public Term {
 public:
  Vector3d w;
  std::vector<Vector3d> ref;

  void add(const NodeEval& e, double nw) const override {
    const Vector3d r = e.x.head<3>() - ref[e.k];
    e.cost += nw * 0.5 * r.dot(w.cwiseProduct(r));
    if (!e.derivatives) return;
    e.Lx.head<3>() += nw * w.cwiseProduct(r);
    for (int i = 0; i < 3; ++i) e.Lxx(i, i) += nw * w[i];
  }
};

// costs.InputRegularization: 0.5 u' R u.
class InputRegularization : public Term {
 public:
  VectorXd r;

  void add(const NodeEval& e, double nw) const override {
    e.cost += nw * 0.5 * e.u.dot(r.cwiseProduct(e.u));
    if (!e.derivatives) return;
    e.Lu += nw * r.cwiseProduct(e.u);
    e.Luu.diagonal() += nw * r;
  }
};

// costs.PostureRegularization: 0.5 sum w_i (x_i - nominal_i)^2.
class Posture : public Term {
 public:
  VectorXd nominal, w;

  void add(const NodeEval& e, double nw) const override {
    double v = 0.0;
    for (Eigen::Index i = 0; i < e.x.size(); ++i) {
      const double r = e.x[i] - nominal[i];
      v += w[i] * r * r;
      if (e.derivatives) {
        e.Lx[i] += nw * w[i] * r;
        e.Lxx(i, i) += nw * w[i];
      }
    }
    e.cost += nw * 0.5 * v;
  }
};

// constraints.BoxLimits: lower <= v_i <= upper (margins already applied) on x or u.
class BoxLimits : public Term {
 public:
  std::vector<int> index;
  VectorXd lower, upper;
  Barrier barrier;

  void add(const NodeEval& e, double nw) const override {
    const Eigen::Ref<const VectorXd>& v = on_input ? e.u : e.x;
    VectorXd& grad = on_input ? e.Lu : e.Lx;
    MatrixXd& hess = on_input ? e.Luu : e.Lxx;
    for (std::size_t m = 0; m < index.size(); ++m) {
      const int i = index[m];
      double v0, a0, b0, v1, a1, b1;
      barrier.eval(v[i] - lower[m], v0, a0, b0);
      barrier.eval(upper[m] - v[i], v1, a1, b1);
      e.cost += nw * (v0 + v1);
      if (!e.derivatives) continue;
      grad[i] += nw * (a0 - a1);
      hess(i, i) += nw * (b0 + b1);
    }
  }
};

// constraints.LinearInputLimits: |A u| <= b row by row (the wheel speeds).
class LinearInputLimits : public Term {
 public:
  MatrixXd A;
  VectorXd b;
  Barrier barrier;

  void add(const NodeEval& e, double nw) const override {
    for (Eigen::Index i = 0; i < A.rows(); ++i) {
      const double Au = A.row(i).dot(e.u);
      double v0, a0, b0, v1, a1, b1;
      barrier.eval(b[i] - Au, v0, a0, b0);  // row -A_i
      barrier.eval(b[i] + Au, v1, a1, b1);  // row +A_i
      e.cost += nw * (v0 + v1);
      if (!e.derivatives) continue;
      e.Lu += nw * (a1 - a0) * A.row(i).transpose();
      e.Luu.noalias() += nw * (b0 + b1) * A.row(i).transpose() * A.row(i);
    }
  }
};

// kernels._arm_row: g[3 + j] += sign * n . (z_j x (p - o_j)) for the joints that move p.
inline void arm_row(const Kinematics& kin, const Vector3d& p, const Vector3d& n, int n_joints,
                    double sign, VectorXd& g) {
  for (int j = 0; j < n_joints; ++j) {
    g[3 + j] += sign * n.dot(kin.joint_z[j].cross(p - kin.joint_o[j]));
  }
}

inline void accumulate(const NodeEval& e, double nw, double v, double p1, double p2) {
  e.cost += nw * v;
  if (!e.derivatives) return;
  e.Lx.noalias() += (nw * p1) * e.g;
  e.Lxx.noalias() += (nw * p2) * e.g * e.g.transpose();
}

// constraints.SelfCollision (kernels.self_collision_quadratic), in base_link.
class SelfCollision : public Term {
 public:
  std::vector<int> arm, distal, proximal;
  std::vector<Vector3d> box_centre, box_half;
  double margin = 0.0;
  Barrier barrier;

  void add(const NodeEval& e, double nw) const override {
    const RobotGeometry& g = e.robot;
    const Kinematics& kin = e.kin;
    for (int s : arm) {
      const Vector3d& p = kin.sphere_p_base[s];
      for (std::size_t k = 0; k < box_centre.size(); ++k) {
        double qmax = -std::numeric_limits<double>::infinity(), out2 = 0.0;
        for (int r = 0; r < 3; ++r) {
          const double qr = std::abs(p[r] - box_centre[k][r]) - box_half[k][r];
          qmax = std::max(qmax, qr);
          if (qr > 0.0) out2 += qr * qr;
        }
        const bool outside = qmax > 0.0;
        const double norm = std::sqrt(out2);
        const double h = (outside ? norm : qmax) - g.sphere_radius[s] - margin;
        if (h >= barrier.activation) continue;
        double v, p1, p2;
        barrier.eval(h, v, p1, p2);
        if (e.derivatives) {
          double ties = 0.0;
          for (int r = 0; r < 3; ++r) {
            if (std::abs(p[r] - box_centre[k][r]) - box_half[k][r] == qmax) ties += 1.0;
          }
          const double inv = 1.0 / std::max(norm, 1e-9);
          Vector3d n;
          for (int r = 0; r < 3; ++r) {
            const double d = p[r] - box_centre[k][r];
            const double qr = std::abs(d) - box_half[k][r];
            const double gr = outside ? std::max(qr, 0.0) * inv : (qr == qmax ? 1.0 : 0.0) / ties;
            n[r] = d >= 0.0 ? gr : -gr;
          }
          e.g.setZero();
          arm_row(kin, p, n, g.sphere_n_joints[s], 1.0, e.g);
        }
        accumulate(e, nw, v, p1, p2);
      }
    }
    for (int sa : distal) {
      for (int sb : proximal) {
        const Vector3d d = kin.sphere_p_base[sa] - kin.sphere_p_base[sb];
        const double dist = d.norm();
        const double h = dist - g.sphere_radius[sa] - g.sphere_radius[sb] - margin;
        if (h >= barrier.activation) continue;
        double v, p1, p2;
        barrier.eval(h, v, p1, p2);
        if (e.derivatives) {
          const Vector3d n = dist > 1e-9 ? Vector3d(d / dist) : Vector3d(0.0, 0.0, 1.0);
          e.g.setZero();
          arm_row(kin, kin.sphere_p_base[sa], n, g.sphere_n_joints[sa], 1.0, e.g);
          arm_row(kin, kin.sphere_p_base[sb], n, g.sphere_n_joints[sb], -1.0, e.g);
        }
        accumulate(e, nw, v, p1, p2);
      }
    }
  }
};

// constraints.ObstacleClearance (kernels.sphere_clearance_quadratic): every robot sphere against
// the obstacle spheres at the node's time.
class ObstacleClearance : public Term {
 public:
  std::vector<std::vector<Vector3d>> centres;  // [node][obstacle]
  std::vector<double> radius;
  double margin = 0.0;
  Barrier barrier;

  void add(const NodeEval& e, double nw) const override {
    const RobotGeometry& g = e.robot;
    const Kinematics& kin = e.kin;
    const std::vector<Vector3d>& C = centres[e.k];
    for (std::size_t s = 0; s < kin.sphere_p.size(); ++s) {
      for (std::size_t o = 0; o < C.size(); ++o) {
        const Vector3d d = kin.sphere_p[s] - C[o];
        const double dist = d.norm();
        const double h = dist - g.sphere_radius[s] - radius[o] - margin;
        if (h >= barrier.activation) continue;
        double v, p1, p2;
        barrier.eval(h, v, p1, p2);
        if (e.derivatives) {
          const Vector3d n = dist > 1e-9 ? Vector3d(d / dist) : Vector3d(0.0, 0.0, 1.0);
          e.g.setZero();
          e.g[0] = n[0];
          e.g[1] = n[1];
          const double rx = kin.sphere_p[s][0] - e.x[0];
          const double ry = kin.sphere_p[s][1] - e.x[1];
          e.g[2] = -n[0] * ry + n[1] * rx;
          const Vector3d nb(kin.cy * n[0] + kin.sy * n[1], -kin.sy * n[0] + kin.cy * n[1], n[2]);
          arm_row(kin, kin.sphere_p_base[s], nb, g.sphere_n_joints[s], 1.0, e.g);
        }
        accumulate(e, nw, v, p1, p2);
      }
    }
  }
};

// Term kinds as the Python writer numbers them (bench/mpc_crocoddyl_cpp.py, _TermKind).
enum TermKind {
  kEeTracking = 1,
  kBaseTracking = 2,
  kInputRegularization = 3,
  kPosture = 4,
  kBoxLimits = 5,
  kLinearInputLimits = 6,
  kSelfCollision = 7,
  kObstacleClearance = 8,
};

// One bound problem: start state and its terms (in the problem's order).
struct HorizonSpec {
  VectorXd x0;
  std::vector<std::shared_ptr<const Term>> terms;

  static HorizonSpec read(const NamedArrays& f, const std::string& p, const RobotGeometry& g) {
    HorizonSpec h;
    h.x0 = vecx(f.get(p + "x0"));
    const int count = static_cast<int>(f.scalar(p + "terms"));
    for (int j = 0; j < count; ++j) {
      const std::string t = p + "t" + std::to_string(j) + "/";
      const int kind = static_cast<int>(f.scalar(t + "kind"));
      std::shared_ptr<Term> term;
      const auto barrier = [&]() { return barrier_from(f.get(t + "barrier")); };
      const int nodes = g.N + 1;
      switch (kind) {
        case kEeTracking: {
          auto a = std::make_shared<EeTracking>();
          a->w = Eigen::Map<const Eigen::Matrix<double, 6, 1>>(f.get(t + "w").data.data());
          for (int k = 0; k < nodes; ++k) {
            a->p_ref.push_back(vec3(f.get(t + "p_ref"), 3 * k));
            a->rot_ref.push_back(mat3(f.get(t + "rot_ref"), 9 * k));
          }
          term = a;
          break;
        }
        case kBaseTracking: {
          auto a = std::make_shared<BaseTracking>();
          a->w = vec3(f.get(t + "w"));
          for (int k = 0; k < nodes; ++k) a->ref.push_back(vec3(f.get(t + "ref"), 3 * k));
          term = a;
          break;
        }
        case kInputRegularization: {
          auto a = std::make_shared<InputRegularization>();
          a->r = vecx(f.get(t + "r"));
          term = a;
          break;
        }
        case kPosture: {
          auto a = std::make_shared<Posture>();
          a->nominal = vecx(f.get(t + "nominal"));
          a->w = vecx(f.get(t + "w"));
          term = a;
          break;
        }
        case kBoxLimits: {
          auto a = std::make_shared<BoxLimits>();
          a->index = ints(f.get(t + "index"));
          a->lower = vecx(f.get(t + "lower"));
          a->upper = vecx(f.get(t + "upper"));
          a->barrier = barrier();
          term = a;
          break;
        }
        case kLinearInputLimits: {
          auto a = std::make_shared<LinearInputLimits>();
          const NamedArray& A = f.get(t + "A");
          a->A = Eigen::Map<const MatrixXdRow>(A.data.data(), static_cast<Eigen::Index>(A.shape[0]),
                                               static_cast<Eigen::Index>(A.shape[1]));
          a->b = vecx(f.get(t + "b"));
          a->barrier = barrier();
          term = a;
          break;
        }
        case kSelfCollision: {
          auto a = std::make_shared<SelfCollision>();
          a->arm = ints(f.get(t + "arm"));
          a->distal = ints(f.get(t + "distal"));
          a->proximal = ints(f.get(t + "proximal"));
          const NamedArray& c = f.get(t + "box_centre");
          const NamedArray& hh = f.get(t + "box_half");
          for (std::size_t b = 0; b < c.size() / 3; ++b) {
            a->box_centre.push_back(vec3(c, 3 * b));
            a->box_half.push_back(vec3(hh, 3 * b));
          }
          a->margin = f.scalar(t + "margin");
          a->barrier = barrier();
          term = a;
          break;
        }
        case kObstacleClearance: {
          auto a = std::make_shared<ObstacleClearance>();
          const NamedArray& r = f.get(t + "radius");
          a->radius.assign(r.data.begin(), r.data.end());
          const NamedArray& c = f.get(t + "centres");  // (N + 1, O, 3)
          const std::size_t O = a->radius.size();
          for (int k = 0; k < nodes; ++k) {
            std::vector<Vector3d> at;
            for (std::size_t o = 0; o < O; ++o) at.push_back(vec3(c, 3 * (O * k + o)));
            a->centres.push_back(at);
          }
          a->margin = f.scalar(t + "margin");
          a->barrier = barrier();
          term = a;
          break;
        }
        default:
          throw std::runtime_error(t + "kind " + std::to_string(kind) + " is not a known term");
      }
      term->on_input = f.scalar(t + "on_input") != 0.0;
      term->node_weights = vecx(f.get(t + "node_weights"));
      h.terms.push_back(term);
    }
    return h;
  }
};

struct WholeBodyActionData : public crocoddyl::ActionDataAbstract {
  template <typename Model>
  explicit WholeBodyActionData(Model* const model)
      : crocoddyl::ActionDataAbstract(model), g(VectorXd::Zero(model->get_state()->get_nx())) {}

  Kinematics kin;
  VectorXd g;
};

// Node k of the horizon: running (k < N, cost dt L(x, u) and the kinematic step) or terminal.
class WholeBodyActionModel : public crocoddyl::ActionModelAbstract {
 public:
  WholeBodyActionModel(std::shared_ptr<const RobotGeometry> robot,
                       std::shared_ptr<const HorizonSpec> spec, int k)
      : crocoddyl::ActionModelAbstract(std::make_shared<crocoddyl::StateVector>(robot->nx),
                                       static_cast<std::size_t>(robot->nu), 0),
        robot_(std::move(robot)),
        spec_(std::move(spec)),
        k_(k),
        terminal_(k == robot_->N) {
    for (const auto& t : spec_->terms) {
      if (t->on_input && terminal_) continue;
      const double w = t->node_weights[k_];
      if (w != 0.0) active_.push_back({t, w});
    }
  }

  void calc(const std::shared_ptr<crocoddyl::ActionDataAbstract>& data,
            const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u) override {
    evaluate(data, x, u, false);
    if (terminal_) {
      data->xnext = x;
      return;
    }
    const RobotGeometry& g = *robot_;
    const double dt = g.dt, w = u[g.nb - 1];
    const double ym = x[2] + 0.5 * dt * w, c = std::cos(ym), s = std::sin(ym);
    data->xnext = x;
    if (g.omni) {
      data->xnext[0] += dt * (c * u[0] - s * u[1]);
      data->xnext[1] += dt * (s * u[0] + c * u[1]);
    } else {
      data->xnext[0] += dt * c * u[0];
      data->xnext[1] += dt * s * u[0];
    }
    data->xnext[2] += dt * w;
    for (int i = 3; i < g.nx; ++i) data->xnext[i] += dt * u[g.nb + i - 3];
  }

  void calc(const std::shared_ptr<crocoddyl::ActionDataAbstract>& data,
            const Eigen::Ref<const VectorXd>& x) override {
    evaluate(data, x, unone_, false, true);
    data->xnext = x;
  }

  void calcDiff(const std::shared_ptr<crocoddyl::ActionDataAbstract>& data,
                const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u) override {
    evaluate(data, x, u, true);
    data->Lxu.setZero();
    if (terminal_) return;
    const RobotGeometry& g = *robot_;
    const double dt = g.dt;
    const int wi = g.nb - 1;
    const double ym = x[2] + 0.5 * dt * u[wi], c = std::cos(ym), s = std::sin(ym);
    double dvx, dvy;
    data->Fx.setIdentity();
    data->Fu.setZero();
    if (g.omni) {
      dvx = -s * u[0] - c * u[1];
      dvy = c * u[0] - s * u[1];
      data->Fu(0, 0) = dt * c;
      data->Fu(0, 1) = -dt * s;
      data->Fu(1, 0) = dt * s;
      data->Fu(1, 1) = dt * c;
    } else {
      dvx = -s * u[0];
      dvy = c * u[0];
      data->Fu(0, 0) = dt * c;
      data->Fu(1, 0) = dt * s;
    }
    data->Fx(0, 2) += dt * dvx;
    data->Fx(1, 2) += dt * dvy;
    data->Fu(0, wi) += dt * dvx * 0.5 * dt;
    data->Fu(1, wi) += dt * dvy * 0.5 * dt;
    data->Fu(2, wi) = dt;
    for (int i = 0; i < g.nx - 3; ++i) data->Fu(3 + i, g.nb + i) = dt;
  }

  void calcDiff(const std::shared_ptr<crocoddyl::ActionDataAbstract>& data,
                const Eigen::Ref<const VectorXd>& x) override {
    evaluate(data, x, unone_, true, true);
  }

  std::shared_ptr<crocoddyl::ActionDataAbstract> createData() override {
    return std::make_shared<WholeBodyActionData>(this);
  }

  bool checkData(const std::shared_ptr<crocoddyl::ActionDataAbstract>& data) override {
    return std::dynamic_pointer_cast<WholeBodyActionData>(data) != nullptr;
  }

  CROCODDYL_BASE_DERIVED_CAST(crocoddyl::ActionModelBase, WholeBodyActionModel)

 private:
  struct Active {
    std::shared_ptr<const Term> term;
    double weight;
  };

  void evaluate(const std::shared_ptr<crocoddyl::ActionDataAbstract>& data,
                const Eigen::Ref<const VectorXd>& x, const Eigen::Ref<const VectorXd>& u,
                bool derivatives, bool state_only = false) {
    auto* d = static_cast<WholeBodyActionData*>(data.get());
    d->kin.compute(*robot_, x, derivatives);
    double cost = 0.0;
    if (derivatives) {
      d->Lx.setZero();
      d->Lxx.setZero();
      d->Lu.setZero();
      d->Luu.setZero();
    }
    NodeEval e{*robot_, k_, x, u, d->kin, derivatives, d->g, cost, d->Lx, d->Lu, d->Lxx, d->Luu};
    for (const Active& a : active_) {
      if (state_only && a.term->on_input) continue;
      a.term->add(e, a.weight);
    }
    d->cost = cost;
  }

  std::shared_ptr<const RobotGeometry> robot_;
  std::shared_ptr<const HorizonSpec> spec_;
  int k_;
  bool terminal_;
  std::vector<Active> active_;
};

}  // namespace comanip_bench
