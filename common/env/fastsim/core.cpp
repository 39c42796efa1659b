// The compiled core of common.env.fastsim: highway-env 1.12.1's simulation frames (Road.act,
// Road.step's integration and lane update, the collision broad phase) and the Kinematics
// observation, on arrays, with upstream's expressions term by term.
//
// The Python module around it (compiled.py) loads the vehicles' state into a Core, runs frames,
// and stores the state back. Two things stay in Python, upstream's own code: contacts (pairs
// the conservative collision filter cannot prove apart) and everything outside the road
// (rewards, termination, the action's mapping). Lane ends need nothing: on the one road the
// geometry accepts, ControlledVehicle.follow_road keeps the target lane (RoadNetwork.next_lane
// returns the current index where no road follows).
//
// Exactness: IEEE double arithmetic in upstream's evaluation order (built with
// -ffp-contract=off, no fast-math), the libm transcendentals numpy itself calls, numpy's power
// fast paths, and np.dot's rounding for 2-vectors. compiled.py checks every primitive against
// numpy, bit for bit, before the core is used.

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

namespace py = pybind11;

namespace {

constexpr int KINEMATIC = 0, IDM = 1;           // snapshot.KINEMATIC, snapshot.IDM
constexpr int OK = 0, CONTACTS = 1;                // frame() outcomes
constexpr double MARGIN = 1e-6;                    // collisions.MARGIN [m]
constexpr double QUARTER_PI = M_PI / 4;

// --- numpy's scalar semantics ------------------------------------------------------------

double power(double x, double e) {  // np.power: numpy's fast paths, else libm pow
  if (e == 2.0) return x * x;
  if (e == 0.5) return std::sqrt(x);
  if (e == -1.0) return 1.0 / x;
  if (e == 1.0) return x;
  if (e == 0.0) return 1.0;
  return std::pow(x, e);
}

double dot2(double a0, double a1, double b0, double b1) {  // np.dot of two 2-vectors
  return 0.0 + (a0 * b0 + a1 * b1);
}

double remainder_(double a, double b) {  // Python's and numpy's float %
  double mod = std::fmod(a, b);
  if (b == 0.0) return mod;
  if (mod != 0.0) {
    if ((b < 0) != (mod < 0)) mod += b;
  } else {
    mod = std::copysign(0.0, b);
  }
  return mod;
}

double wrap_to_pi(double x) { return remainder_(x + M_PI, 2 * M_PI) - M_PI; }

double not_zero(double x, double eps = 1e-2) {
  if (std::fabs(x) > eps) return x;
  return x >= 0 ? eps : -eps;
}

double clip(double x, double low, double high) { return x < low ? low : (x > high ? high : x); }
double py_min(double a, double b) { return b < a ? b : a; }  // builtins.min(a, b)
double py_max(double a, double b) { return b > a ? b : a; }  // builtins.max(a, b)

// --- Python attribute access ----------------------------------------------------------------

struct Names {
  py::object position, heading, speed, lane_index, lane, crashed, impact, action, timer,
      target_lane_index, steering, acceleration, LENGTH, WIDTH, diagonal, MAX_SPEED, MIN_SPEED,
      check_collisions, collidable, target_speed, DELTA, COMFORT_ACC_MAX, COMFORT_ACC_MIN,
      DISTANCE_WANTED, TIME_WANTED, POLITENESS, LANE_CHANGE_MIN_ACC_GAIN,
      LANE_CHANGE_MAX_BRAKING_IMPOSED, LANE_CHANGE_DELAY, KP_LATERAL, KP_HEADING,
      MAX_STEERING_ANGLE, ACC_MAX, enable_lane_change;
  Names() {
#define NAME(n) n = py::reinterpret_steal<py::object>(PyUnicode_InternFromString(#n))
    NAME(position); NAME(heading); NAME(speed); NAME(lane_index); NAME(lane); NAME(crashed);
    NAME(impact); NAME(action); NAME(timer); NAME(target_lane_index); NAME(steering);
    NAME(acceleration); NAME(LENGTH); NAME(WIDTH); NAME(diagonal); NAME(MAX_SPEED);
    NAME(MIN_SPEED); NAME(check_collisions); NAME(collidable); NAME(target_speed); NAME(DELTA);
    NAME(COMFORT_ACC_MAX); NAME(COMFORT_ACC_MIN); NAME(DISTANCE_WANTED); NAME(TIME_WANTED);
    NAME(POLITENESS); NAME(LANE_CHANGE_MIN_ACC_GAIN); NAME(LANE_CHANGE_MAX_BRAKING_IMPOSED);
    NAME(LANE_CHANGE_DELAY); NAME(KP_LATERAL); NAME(KP_HEADING); NAME(MAX_STEERING_ANGLE);
    NAME(ACC_MAX); NAME(enable_lane_change);
#undef NAME
  }
};

const Names& names() {
  static Names* n = new Names();  // never freed: outlives interpreter shutdown order issues
  return *n;
}

py::object attr(const py::handle& o, const py::object& name) {
  PyObject* v = PyObject_GetAttr(o.ptr(), name.ptr());
  if (!v) throw py::error_already_set();
  return py::reinterpret_steal<py::object>(v);
}

double as_double(const py::handle& o) {
  double v = PyFloat_AsDouble(o.ptr());  // float(o): numpy scalars and ints too
  if (v == -1.0 && PyErr_Occurred()) throw py::error_already_set();
  return v;
}

double get_double(const py::handle& o, const py::object& name) { return as_double(attr(o, name)); }

bool get_bool(const py::handle& o, const py::object& name) {
  int v = PyObject_IsTrue(attr(o, name).ptr());
  if (v < 0) throw py::error_already_set();
  return v;
}

long lane_number(const py::handle& lane_index) {  // lane_index[2]
  PyObject* item = PySequence_GetItem(lane_index.ptr(), 2);
  if (!item) throw py::error_already_set();
  long k = PyLong_AsLong(item);
  Py_DECREF(item);
  if (k == -1 && PyErr_Occurred()) throw py::error_already_set();
  return k;
}

void set(const py::handle& o, const py::object& name, const py::handle& value) {
  if (PyObject_SetAttr(o.ptr(), name.ptr(), value.ptr()) < 0) throw py::error_already_set();
}

void set_double(const py::handle& o, const py::object& name, double v) {
  set(o, name, py::float_(v));
}

// A float64 vector of 2 (Vehicle.position, RoadObject.impact), read or written in place.
double* vector2(const py::handle& array, bool writable) {
  Py_buffer view;
  int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
  if (PyObject_GetBuffer(array.ptr(), &view, flags) < 0) throw py::error_already_set();
  bool ok = view.ndim == 1 && view.shape[0] == 2 && view.itemsize == 8 && view.format &&
            std::strcmp(view.format, "d") == 0 && view.strides[0] == 8;
  double* data = static_cast<double*>(view.buf);
  PyBuffer_Release(&view);  // the array itself keeps its data alive
  if (!ok) throw py::type_error("accelerated highway-env needs float64 vectors of 2");
  return data;
}

// --- the simulation -------------------------------------------------------------------------

struct Params {  // per-vehicle constants, read once per vehicle list
  int kind;
  double length, width, diagonal, max_speed, min_speed, target_speed;
  bool check_collisions, collidable;
  // IDMVehicle's model (unused for a kinematic vehicle)
  double delta, comfort_acc_max, comfort_acc_min, distance_wanted, time_wanted, politeness,
      lc_min_acc_gain, lc_max_braking_imposed, lc_delay, kp_lateral, kp_heading,
      max_steering_angle, acc_max;
  bool enable_lane_change;
};

struct State {  // per-vehicle dynamic state
  double x, y, heading, speed, timer, steering, acceleration, impact_x, impact_y;
  int lane, target;  // target: -1 for a vehicle that is not a ControlledVehicle
  bool crashed, has_impact;
};

class Core {
 public:
  Core(std::vector<double> start_x, std::vector<double> start_y, std::vector<double> length,
       std::vector<double> width, std::vector<double> heading, std::vector<double> speed_limit,
       std::vector<bool> forbidden, double vehicle_length, py::list lane_indices, py::list lanes)
      : start_x_(std::move(start_x)), start_y_(std::move(start_y)), length_(std::move(length)),
        width_(std::move(width)), heading_(std::move(heading)),
        speed_limit_(std::move(speed_limit)), forbidden_(std::move(forbidden)),
        vehicle_length_(vehicle_length), lane_indices_(std::move(lane_indices)),
        lanes_(std::move(lanes)), lane_count_(static_cast<int>(start_x_.size())) {}

  // Vehicle constants, in road order; `kinds` from snapshot.vehicle_kind.
  void set_vehicles(const py::list& vehicles, const std::vector<int>& kinds) {
    const Names& N = names();
    n_ = static_cast<int>(py::len(vehicles));
    params_.assign(n_, Params{});
    state_.assign(n_, State{});
    for (int i = 0; i < n_; ++i) {
      py::handle v = vehicles[i];
      Params& p = params_[i];
      p.kind = kinds[i];
      p.length = get_double(v, N.LENGTH);
      p.width = get_double(v, N.WIDTH);
      p.diagonal = get_double(v, N.diagonal);
      p.max_speed = get_double(v, N.MAX_SPEED);
      p.min_speed = get_double(v, N.MIN_SPEED);
      p.check_collisions = get_bool(v, N.check_collisions);
      p.collidable = get_bool(v, N.collidable);
      PyObject* ts = PyObject_GetAttr(v.ptr(), N.target_speed.ptr());  // getattr(v, ..., 0)
      if (ts) {
        p.target_speed = as_double(py::reinterpret_steal<py::object>(ts));
      } else {
        PyErr_Clear();
        p.target_speed = 0.0;
      }
      if (p.kind != IDM) continue;
      p.delta = get_double(v, N.DELTA);
      p.comfort_acc_max = get_double(v, N.COMFORT_ACC_MAX);
      p.comfort_acc_min = get_double(v, N.COMFORT_ACC_MIN);
      p.distance_wanted = get_double(v, N.DISTANCE_WANTED);
      p.time_wanted = get_double(v, N.TIME_WANTED);
      p.politeness = get_double(v, N.POLITENESS);
      p.lc_min_acc_gain = get_double(v, N.LANE_CHANGE_MIN_ACC_GAIN);
      p.lc_max_braking_imposed = get_double(v, N.LANE_CHANGE_MAX_BRAKING_IMPOSED);
      p.lc_delay = get_double(v, N.LANE_CHANGE_DELAY);
      p.kp_lateral = get_double(v, N.KP_LATERAL);
      p.kp_heading = get_double(v, N.KP_HEADING);
      p.max_steering_angle = get_double(v, N.MAX_STEERING_ANGLE);
      p.acc_max = get_double(v, N.ACC_MAX);
      p.enable_lane_change = get_bool(v, N.enable_lane_change);
    }
  }

  // Every vehicle's dynamic state from its Python object.
  void load(const py::list& vehicles) {
    check_count(vehicles);
    for (int i = 0; i < n_; ++i) load_vehicle(i, vehicles[i]);
  }

  // The dynamic state of the vehicles at `rows` only: the others already hold theirs.
  void load_rows(const py::list& vehicles, const std::vector<int>& rows) {
    check_count(vehicles);
    for (int i : rows) {
      if (i < 0 || i >= n_) throw py::index_error("accelerated highway-env: no such vehicle row");
      load_vehicle(i, vehicles[i]);
    }
  }

  // Every vehicle's dynamic state back into its Python object (positions in place).
  void store(const py::list& vehicles) const {
    const Names& N = names();
    check_count(vehicles);
    for (int i = 0; i < n_; ++i) {
      py::handle v = vehicles[i];
      const State& s = state_[i];
      double* position = vector2(attr(v, N.position), true);
      position[0] = s.x;
      position[1] = s.y;
      set_double(v, N.heading, s.heading);
      set_double(v, N.speed, s.speed);
      set(v, N.lane_index, lane_indices_[s.lane]);
      set(v, N.lane, lanes_[s.lane]);
      set(v, N.crashed, py::bool_(s.crashed));
      if (!s.has_impact) set(v, N.impact, py::none());
      py::object action = attr(v, N.action);
      if (PyObject_SetItem(action.ptr(), N.steering.ptr(), py::float_(s.steering).ptr()) < 0 ||
          PyObject_SetItem(action.ptr(), N.acceleration.ptr(),
                           py::float_(s.acceleration).ptr()) < 0)
        throw py::error_already_set();
      if (params_[i].kind == IDM) {
        set(v, N.target_lane_index, lane_indices_[s.target]);
        set_double(v, N.timer, s.timer);
      }
    }
  }

  // One frame: Road.act, then Road.step's integration and lane update, then the collision
  // filter. CONTACTS: the frame is done but for the pairs in contacts(), for upstream's
  // handle_collisions.
  int frame(double dt) {
    snapshot();
    for (int i = 0; i < n_; ++i)
      if (params_[i].kind == IDM) idm_act(i);
    for (int i = 0; i < n_; ++i) integrate(i, dt);
    for (int i = 0; i < n_; ++i) state_[i].lane = closest_lane(state_[i]);
    return collide(dt) ? CONTACTS : OK;
  }

  std::vector<std::pair<int, int>> contacts() const { return contacts_; }

  // For tests: the collision filter's candidate pairs, and the neighbour tables ([lane][i]:
  // the index Road.neighbour_vehicles returns, or -1), of the loaded state.
  std::vector<std::pair<int, int>> collision_candidates(double dt) {
    collide(dt);
    return contacts_;
  }

  std::pair<std::vector<std::vector<int>>, std::vector<std::vector<int>>> neighbours() {
    snapshot();
    std::vector<std::vector<int>> front(lane_count_), rear(lane_count_);
    for (int k = 0; k < lane_count_; ++k) {
      front[k].assign(front_.begin() + k * n_, front_.begin() + (k + 1) * n_);
      rear[k].assign(rear_.begin() + k * n_, rear_.begin() + (k + 1) * n_);
    }
    return {front, rear};
  }

  // KinematicObservation.observe (order "sorted") for vehicle `ego`. `features` indexes
  // presence, x, y, vx, vy; `ranges` holds (low, high) per feature, NaN where not normalised.
  py::array_t<float> observe(int ego, int vehicles_count, bool see_behind,
                             double perception_distance, bool absolute, bool clip_values,
                             const std::vector<int>& features, const std::vector<double>& ranges) {
    if (ego < 0 || ego >= n_) throw py::index_error("observer vehicle not on the road");
    const State& e = state_[ego];
    std::vector<int> found;
    std::vector<double> ahead(n_);
    const double start = start_x_[e.lane];
    for (int k = 0; k < n_; ++k) {
      const State& v = state_[k];
      double dx = v.x - e.x, dy = v.y - e.y;
      ahead[k] = (v.x - start) - (e.x - start);  // ego.lane_distance_to(v)
      if (k == ego || !(std::sqrt(dot2(dx, dy, dx, dy)) < perception_distance)) continue;
      if (!see_behind && !(-2 * params_[ego].length < ahead[k])) continue;
      found.push_back(k);
    }
    std::stable_sort(found.begin(), found.end(), [&](int a, int b) {
      return std::fabs(ahead[a]) < std::fabs(ahead[b]);
    });
    const int count = vehicles_count - 1;
    if (count && static_cast<int>(found.size()) > count) found.resize(count);
    std::vector<int> rows{ego};
    const int keep = std::min<int>(static_cast<int>(found.size()), vehicles_count - 1);
    rows.insert(rows.end(), found.end() - keep, found.end());  // close[-vehicles_count + 1:]

    const int width = static_cast<int>(features.size());
    py::array_t<float> out({vehicles_count, width});
    float* o = out.mutable_data();
    std::fill(o, o + vehicles_count * width, 0.0f);
    double origin[5];
    row_values(ego, origin);
    for (size_t r = 0; r < rows.size() && static_cast<int>(r) < vehicles_count; ++r) {
      double values[5];
      row_values(rows[r], values);
      if (!absolute && r > 0)  // Vehicle.to_dict(origin): d[key] -= origin_dict[key]
        for (int f = 1; f < 5; ++f) values[f] -= origin[f];
      for (int c = 0; c < width; ++c) {
        const int f = features[c];
        double x = values[f];
        const double low = ranges[2 * f], high = ranges[2 * f + 1];
        if (!std::isnan(low)) {  // utils.lmap(x, [low, high], [-1, 1]), then np.clip
          x = -1 + (x - low) * (1 - -1) / (high - low);
          if (clip_values) x = clip(x, -1, 1);
        }
        o[r * width + c] = static_cast<float>(x);
      }
    }
    return out;
  }

  // The core's primitives on numpy-made inputs, for compiled.py's bit-for-bit check: unary
  // functions of a, binary ones of (a, b), and "dot" of the 2-vectors (a[2k], a[2k+1]) and
  // (b[2k], b[2k+1]).
  static std::vector<double> probe(const std::string& name, const std::vector<double>& a,
                                   const std::vector<double>& b) {
    std::vector<double> out;
    if (name == "dot") {
      for (size_t k = 0; k + 1 < a.size(); k += 2)
        out.push_back(dot2(a[k], a[k + 1], b[k], b[k + 1]));
      return out;
    }
    double (*unary)(double) = nullptr;
    double (*binary)(double, double) = nullptr;
    if (name == "sin") unary = [](double x) { return std::sin(x); };
    else if (name == "cos") unary = [](double x) { return std::cos(x); };
    else if (name == "tan") unary = [](double x) { return std::tan(x); };
    else if (name == "arctan") unary = [](double x) { return std::atan(x); };
    else if (name == "arcsin") unary = [](double x) { return std::asin(x); };
    else if (name == "sqrt") unary = [](double x) { return std::sqrt(x); };
    else if (name == "power") binary = power;
    else if (name == "remainder") binary = remainder_;
    else throw py::value_error("unknown primitive " + name);
    for (size_t i = 0; i < a.size(); ++i) out.push_back(unary ? unary(a[i]) : binary(a[i], b[i]));
    return out;
  }

 private:
  void load_vehicle(int i, py::handle v) {
    const Names& N = names();
    State& s = state_[i];
    const double* position = vector2(attr(v, N.position), false);
    s.x = position[0];
    s.y = position[1];
    s.heading = get_double(v, N.heading);
    s.speed = get_double(v, N.speed);
    s.lane = static_cast<int>(lane_number(attr(v, N.lane_index)));
    s.crashed = get_bool(v, N.crashed);
    py::object impact = attr(v, N.impact);
    s.has_impact = !impact.is_none();
    if (s.has_impact) {
      const double* d = vector2(impact, false);
      s.impact_x = d[0];
      s.impact_y = d[1];
    }
    py::object action = attr(v, N.action);
    s.steering = item(action, N.steering);
    s.acceleration = item(action, N.acceleration);
    if (params_[i].kind == IDM) {
      s.target = static_cast<int>(lane_number(attr(v, N.target_lane_index)));
      s.timer = get_double(v, N.timer);
    } else {
      s.target = -1;
    }
    if (s.lane < 0 || s.lane >= lane_count_ || s.target >= lane_count_)
      throw py::value_error("accelerated highway-env: a lane index outside the road");
  }

  void check_count(const py::list& vehicles) const {
    if (static_cast<int>(py::len(vehicles)) != n_)
      throw py::value_error("accelerated highway-env: the vehicle list changed size");
  }

  static double item(const py::handle& dict, const py::object& key) {
    PyObject* v = PyObject_GetItem(dict.ptr(), key.ptr());
    if (!v) throw py::error_already_set();
    return as_double(py::reinterpret_steal<py::object>(v));
  }

  void row_values(int k, double* values) const {  // presence, x, y, vx, vy (Vehicle.to_dict)
    const State& v = state_[k];
    const double c = std::cos(v.heading), s = std::sin(v.heading);
    values[0] = 1.0;
    values[1] = v.x;
    values[2] = v.y;
    values[3] = v.speed * c;
    values[4] = v.speed * s;
  }

  // snapshot.Snapshot: lane coordinates of every vehicle on every lane, then both neighbours
  // of every vehicle on every lane (Road.neighbour_vehicles' scan order and tie rules).
  void snapshot() {
    const int L = lane_count_, n = n_;
    s_.resize(L * n);
    lat_.resize(L * n);
    on_lane_.resize(L * n);
    front_.assign(L * n, -1);
    rear_.assign(L * n, -1);
    directions();
    for (int k = 0; k < L; ++k) {
      for (int i = 0; i < n; ++i) {
        const double s = state_[i].x - start_x_[k], lat = state_[i].y - start_y_[k];
        s_[k * n + i] = s;
        lat_[k * n + i] = lat;
        on_lane_[k * n + i] = std::fabs(lat) <= width_[k] / 2 + 1 && -vehicle_length_ <= s &&
                              s < length_[k] + vehicle_length_;
      }
      const double* s = &s_[k * n];
      for (int i = 0; i < n; ++i) {
        int front = -1, rear = -1;
        for (int j = 0; j < n; ++j) {
          if (j == i || !on_lane_[k * n + j]) continue;
          if (s[i] <= s[j] && (front < 0 || s[j] <= s[front])) front = j;
          if (s[j] < s[i] && (rear < 0 || s[j] > s[rear])) rear = j;
        }
        front_[k * n + i] = front;
        rear_[k * n + i] = rear;
      }
    }
  }

  void directions() {  // RoadObject.direction of every vehicle: (cos, sin) of its heading
    dir_x_.resize(n_);
    dir_y_.resize(n_);
    for (int i = 0; i < n_; ++i) {
      dir_x_[i] = std::cos(state_[i].heading);
      dir_y_[i] = std::sin(state_[i].heading);
    }
  }

  double sc(int lane, int i) const { return s_[lane * n_ + i]; }
  double latc(int lane, int i) const { return lat_[lane * n_ + i]; }
  double vel_x(int i) const { return state_[i].speed * dir_x_[i]; }
  double vel_y(int i) const { return state_[i].speed * dir_y_[i]; }

  void idm_act(int i) {  // behavior.idm_act
    State& me = state_[i];
    const Params& p = params_[i];
    if (me.crashed) return;
    if (p.enable_lane_change) change_lane_policy(i);
    const int target = me.target;
    const double steering =
        clip(steering_control(i, target), -p.max_steering_angle, p.max_steering_angle);
    const int lane = me.lane;
    double acceleration = idm_acceleration(i, i, front_[lane * n_ + i]);
    if (lane != target)
      acceleration = py_min(acceleration, idm_acceleration(i, i, front_[target * n_ + i]));
    acceleration = clip(acceleration, -p.acc_max, p.acc_max);
    me.steering = steering;
    me.acceleration = acceleration;
  }

  double steering_control(int i, int target) const {  // ControlledVehicle.steering_control
    const Params& p = params_[i];
    const double speed = state_[i].speed;
    const double lane_future_heading = heading_[target];
    const double lateral_speed_command = -p.kp_lateral * latc(target, i);
    const double heading_command =
        std::asin(clip(lateral_speed_command / not_zero(speed), -1.0, 1.0));
    const double heading_ref = lane_future_heading + clip(heading_command, -QUARTER_PI, QUARTER_PI);
    const double heading_rate_command = p.kp_heading * wrap_to_pi(heading_ref - state_[i].heading);
    const double slip_angle =
        std::asin(clip(p.length / 2 / not_zero(speed) * heading_rate_command, -1.0, 1.0));
    const double steering_angle = std::atan(2 * std::tan(slip_angle));
    return clip(steering_angle, -p.max_steering_angle, p.max_steering_angle);
  }

  double idm_acceleration(int me, int ego, int front) const {  // IDMVehicle.acceleration
    if (ego < 0) return 0;
    const Params& m = params_[me];
    double target_speed = params_[ego].target_speed;
    const int lane = state_[ego].lane;
    const double limit = speed_limit_[lane];
    if (!std::isnan(limit)) target_speed = clip(target_speed, 0, limit);
    const double speed = state_[ego].speed;
    double acceleration =
        m.comfort_acc_max *
        (1 - power((0 > speed ? 0.0 : speed) / std::fabs(not_zero(target_speed)), m.delta));
    if (front >= 0) {
      const double d = sc(lane, front) - sc(lane, ego);  // RoadObject.lane_distance_to
      acceleration -= m.comfort_acc_max * power(desired_gap(me, ego, front) / not_zero(d), 2);
    }
    return acceleration;
  }

  double desired_gap(int me, int ego, int front) const {  // IDMVehicle.desired_gap (projected)
    const Params& m = params_[me];
    const double ab = -m.comfort_acc_max * m.comfort_acc_min;
    const double dv = dot2(vel_x(ego) - vel_x(front), vel_y(ego) - vel_y(front), dir_x_[ego],
                           dir_y_[ego]);
    const double speed = state_[ego].speed;
    return m.distance_wanted + speed * m.time_wanted + speed * dv / (2 * std::sqrt(ab));
  }

  void change_lane_policy(int i) {  // IDMVehicle.change_lane_policy
    State& me = state_[i];
    const Params& p = params_[i];
    const int lane = me.lane, target = me.target;
    if (lane != target) {  // abort if another vehicle not yet on our target lane heads there
      for (int j = 0; j < n_; ++j) {
        if (j == i || state_[j].target != target || state_[j].lane == target) continue;
        const double d = sc(lane, j) - sc(lane, i);
        if (0 < d && d < desired_gap(i, i, j)) {
          me.target = lane;
          break;
        }
      }
      return;
    }
    if (!(p.lc_delay < me.timer)) return;  // utils.do_every
    me.timer = 0;
    for (int side : {lane - 1, lane + 1}) {
      if (side < 0 || side >= lane_count_) continue;
      const double s = sc(side, i), lat = latc(side, i);
      if (forbidden_[side] || !(std::fabs(lat) <= 2 * width_[side] && 0 <= s &&
                                s < length_[side] + vehicle_length_))
        continue;  // AbstractLane.is_reachable_from
      if (std::fabs(me.speed) < 1) continue;
      if (mobil(i, side)) me.target = side;
    }
  }

  bool mobil(int i, int side) const {  // IDMVehicle.mobil, route-less
    const Params& p = params_[i];
    const int new_preceding = front_[side * n_ + i], new_following = rear_[side * n_ + i];
    const double new_following_a = idm_acceleration(i, new_following, new_preceding);
    const double new_following_pred_a = idm_acceleration(i, new_following, i);
    if (new_following_pred_a < -p.lc_max_braking_imposed) return false;
    const int lane = state_[i].lane;
    const int old_preceding = front_[lane * n_ + i], old_following = rear_[lane * n_ + i];
    const double self_pred_a = idm_acceleration(i, i, new_preceding);
    const double self_a = idm_acceleration(i, i, old_preceding);
    const double old_following_a = idm_acceleration(i, old_following, i);
    const double old_following_pred_a = idm_acceleration(i, old_following, old_preceding);
    const double jerk = self_pred_a - self_a +
                        p.politeness * (new_following_pred_a - new_following_a +
                                        old_following_pred_a - old_following_a);
    return !(jerk < p.lc_min_acc_gain);
  }

  void integrate(int i, double dt) {  // IDMVehicle.step / Vehicle.step (dynamics.integrate)
    State& v = state_[i];
    const Params& p = params_[i];
    if (p.kind == IDM) v.timer += dt;
    if (v.crashed) {
      v.steering = 0;
      v.acceleration = -1.0 * v.speed;
    }
    const double speed = v.speed;
    if (speed > p.max_speed)
      v.acceleration = py_min(v.acceleration, 1.0 * (p.max_speed - speed));
    else if (speed < p.min_speed)
      v.acceleration = py_max(v.acceleration, 1.0 * (p.min_speed - speed));
    const double beta = std::atan(1.0 / 2 * std::tan(v.steering));
    const double course = v.heading + beta;
    double x = v.x + speed * std::cos(course) * dt;
    double y = v.y + speed * std::sin(course) * dt;
    if (v.has_impact) {
      x += v.impact_x;
      y += v.impact_y;
      v.crashed = true;
      v.has_impact = false;
    }
    v.x = x;
    v.y = y;
    v.heading += speed * std::sin(beta) / (p.length / 2) * dt;
    v.speed += v.acceleration * dt;
  }

  int closest_lane(const State& v) const {  // RoadNetwork.get_closest_lane_index
    int best = 0;
    double best_distance = std::numeric_limits<double>::infinity();
    for (int k = 0; k < lane_count_; ++k) {
      const double s = v.x - start_x_[k], r = v.y - start_y_[k];
      const double angle =
          std::fabs(remainder_(v.heading - heading_[k] + M_PI, 2 * M_PI) - M_PI);
      const double distance = std::fabs(r) + py_max(s - length_[k], 0) + py_max(0 - s, 0) +
                              1.0 * angle;
      if (k == 0 || distance < best_distance) {  // np.argmin: the first minimum
        best = k;
        best_distance = distance;
      }
    }
    return best;
  }

  // collisions.handle_collisions' broad phase and separating-axis filter: true if some pair
  // may touch (those go to upstream's handle_collisions, in (i, j > i) order).
  bool collide(double dt) {
    contacts_.clear();
    directions();
    for (int i = 0; i < n_; ++i) {
      for (int j = i + 1; j < n_; ++j) {
        const Params &a = params_[i], &b = params_[j];
        if (!(a.check_collisions || b.check_collisions) || !a.collidable || !b.collidable)
          continue;
        const double dx = state_[j].x - state_[i].x, dy = state_[j].y - state_[i].y;
        const double reach = (a.diagonal + b.diagonal) / 2 + state_[i].speed * dt + MARGIN;
        if (!(std::sqrt(dx * dx + dy * dy) <= reach)) continue;
        if (!separated(i, j, dx, dy, dt)) contacts_.emplace_back(i, j);
      }
    }
    return !contacts_.empty();
  }

  bool separated(int i, int j, double dx, double dy, double dt) const {  // collisions.separated
    const double rel_x = (vel_x(i) - vel_x(j)) * dt, rel_y = (vel_y(i) - vel_y(j)) * dt;
    auto radius = [&](int k, double nx, double ny) {
      return params_[k].length / 2 * std::fabs(dir_x_[k] * nx + dir_y_[k] * ny) +
             params_[k].width / 2 * std::fabs(dir_x_[k] * ny - dir_y_[k] * nx);
    };
    for (int k : {i, j}) {
      const double axes[2][2] = {{dir_x_[k], dir_y_[k]}, {-dir_y_[k], dir_x_[k]}};
      for (const auto& axis : axes) {
        const double nx = axis[0], ny = axis[1];
        const double centre = dx * nx + dy * ny;
        const double ra = radius(i, nx, ny), rb = radius(j, nx, ny);
        const double sweep = rel_x * nx + rel_y * ny;
        const double low_a = -ra + std::min(sweep, 0.0), high_a = ra + std::max(sweep, 0.0);
        const double gap = std::max(centre - rb - high_a, low_a - (centre + rb));
        if (gap > MARGIN) return true;
      }
    }
    return false;
  }

  std::vector<double> start_x_, start_y_, length_, width_, heading_, speed_limit_;
  std::vector<bool> forbidden_;
  double vehicle_length_;
  py::list lane_indices_, lanes_;
  int lane_count_, n_ = 0;
  std::vector<Params> params_;
  std::vector<State> state_;
  std::vector<double> s_, lat_, dir_x_, dir_y_;
  std::vector<char> on_lane_;
  std::vector<int> front_, rear_;
  std::vector<std::pair<int, int>> contacts_;
};

}  // namespace

PYBIND11_MODULE(_core, m) {
  m.doc() = "The compiled core of common.env.fastsim (see core.cpp).";
  m.attr("SOURCE_HASH") = SOURCE_HASH;
  m.attr("OK") = OK;
  m.attr("CONTACTS") = CONTACTS;
  py::class_<Core>(m, "Core")
      .def(py::init<std::vector<double>, std::vector<double>, std::vector<double>,
                    std::vector<double>, std::vector<double>, std::vector<double>,
                    std::vector<bool>, double, py::list, py::list>())
      .def("set_vehicles", &Core::set_vehicles)
      .def("load", &Core::load)
      .def("load_rows", &Core::load_rows)
      .def("store", &Core::store)
      .def("frame", &Core::frame)
      .def("contacts", &Core::contacts)
      .def("collision_candidates", &Core::collision_candidates)
      .def("neighbours", &Core::neighbours)
      .def("observe", &Core::observe);
  m.def("probe", &Core::probe);
}
