// An engine-side reference runtime for an exported physanim-jax policy, in C++17 over MuJoCo's
// C API and ONNX Runtime's C API: the port of examples/engine_runtime/runtime.py.
//
// Reads only policy.onnx and its sidecar policy.json (the MJCF is inside the sidecar) and runs
// the policy closed loop on MuJoCo: the reference character plays the sidecar's clip, the
// observation is built from the sidecar's observation.layout rows, and the action goes through
// action.smoothing, action.targets and timing.substeps physics steps, in step_order. Each block
// names the sidecar fields it implements, as runtime.py does; float32 is kept exactly where
// runtime.py keeps it, so the two agree to the last bits on most steps.
//
//     runtime policy.json --seconds 4 --out qpos.npy
//     runtime policy.json --check vectors.json

#include <mujoco/mujoco.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <iterator>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "json.h"
#include "onnxruntime_c_api.h"
#include "sha256.h"

namespace {

using Vec3 = std::array<double, 3>;

[[noreturn]] void fail(const std::string& what) { throw std::runtime_error(what); }

std::vector<unsigned char> read_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) fail(path + ": cannot be read");
  return std::vector<unsigned char>(std::istreambuf_iterator<char>(f), std::istreambuf_iterator<char>());
}

std::string read_text(const std::string& path) {
  std::vector<unsigned char> b = read_bytes(path);
  return std::string(b.begin(), b.end());
}

// The file beside `path` named `name` (Path.with_name in runtime.py).
std::string sibling(const std::string& path, const std::string& name) {
  size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? name : path.substr(0, slash + 1) + name;
}

// ----- JSON access: each error names the file and the field's path -----

struct Field {
  const json::Value* v;
  std::string file, path;

  [[noreturn]] void bad(const std::string& what) const { fail(file + ": " + path + ": " + what); }

  void expect(json::Value::Type t) const {
    if (v->type != t) bad(std::string("expected ") + json::type_name(t) + ", found " + json::type_name(v->type));
  }
  Field operator[](const std::string& key) const {
    expect(json::Value::Object);
    const json::Value* item = v->find(key);
    std::string where = path.empty() ? key : path + "." + key;
    if (!item) fail(file + ": " + where + ": missing");
    return {item, file, where};
  }
  Field operator[](size_t i) const {
    expect(json::Value::Array);
    if (i >= v->array.size()) bad("has no item " + std::to_string(i));
    return {&v->array[i], file, path + "[" + std::to_string(i) + "]"};
  }
  bool has(const std::string& key) const { return v->type == json::Value::Object && v->find(key); }
  bool is_null() const { return v->type == json::Value::Null; }
  size_t size() const {
    expect(json::Value::Array);
    return v->array.size();
  }
  double num() const {
    expect(json::Value::Number);
    return v->number;
  }
  long integer() const {
    double x = num();
    if (x != std::floor(x) || std::fabs(x) > 1e15) bad("expected an integer");
    return static_cast<long>(x);
  }
  const std::string& str() const {
    expect(json::Value::String);
    return v->string;
  }
  bool boolean() const {
    expect(json::Value::Bool);
    return v->boolean;
  }
  std::vector<double> numbers(size_t expected_size = size_t(-1)) const {
    size_t n = size();
    if (expected_size != size_t(-1) && n != expected_size)
      bad("has " + std::to_string(n) + " values, expected " + std::to_string(expected_size));
    std::vector<double> out(n);
    for (size_t i = 0; i < n; ++i) out[i] = (*this)[i].num();
    return out;
  }
};

struct Document {
  json::Value root;
  std::string file;
  Document(const std::string& path) : root(json::parse(read_text(path), path)), file(path) {}
  Field top() const { return {&root, file, ""}; }
};

// ----- conventions -----

// observation.quantities.yaw_matrix: Y(h), a rotation about world +Z (row major).
std::array<double, 9> yaw_matrix(double h) {
  double c = std::cos(h), s = std::sin(h);
  return {c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0};
}

// (w, x, y, z) quaternion product a * b (conventions.quaternion).
std::array<double, 4> quat_mul(const double* a, const double* b) {
  return {a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
          a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
          a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
          a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]};
}

// v @ M for a row vector v and a row-major 3x3 M: M^T v.
Vec3 row_times(const Vec3& v, const std::array<double, 9>& m) {
  Vec3 out;
  for (int j = 0; j < 3; ++j) out[j] = v[0] * m[0 * 3 + j] + v[1] * m[1 * 3 + j] + v[2] * m[2 * 3 + j];
  return out;
}

Vec3 sub(const Vec3& a, const Vec3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }

// ----- ONNX Runtime (C API only) -----

class Policy {
 public:
  Policy(const std::vector<unsigned char>& model, const std::string& input, const std::string& output, const std::string& path)
      : input_(input), output_(output), path_(path) {
    // The C API struct is append-only: the header's ORT_API_VERSION is what its declarations
    // need, and a library older than the header returns NULL for it (and prints why).
    const OrtApiBase* base = OrtGetApiBase();
    api_ = base->GetApi(ORT_API_VERSION);
    if (!api_)
      fail(std::string("onnxruntime ") + base->GetVersionString() + " does not offer C API version " +
           std::to_string(ORT_API_VERSION) + " (onnxruntime_c_api.h's ORT_API_VERSION): build with the header of onnxruntime " +
           base->GetVersionString() + " or older");
    check(api_->CreateEnv(ORT_LOGGING_LEVEL_WARNING, "physanim_runtime", &env_), "CreateEnv");
    check(api_->CreateSessionOptions(&options_), "CreateSessionOptions");
    // One thread: an engine calls the policy once per character per control step, and a
    // [1, N_obs] MLP gains nothing from a thread pool. ORT_ENABLE_ALL is what runtime.py's
    // InferenceSession uses, so the graph is fused the same way.
    check(api_->SetIntraOpNumThreads(options_, 1), "SetIntraOpNumThreads");
    check(api_->SetInterOpNumThreads(options_, 1), "SetInterOpNumThreads");
    check(api_->SetSessionGraphOptimizationLevel(options_, ORT_ENABLE_ALL), "SetSessionGraphOptimizationLevel");
    check(api_->CreateSessionFromArray(env_, model.data(), model.size(), options_, &session_), "loading " + path_);
    check(api_->CreateCpuMemoryInfo(OrtArenaAllocator, OrtMemTypeDefault, &memory_), "CreateCpuMemoryInfo");
  }
  ~Policy() {
    if (!api_) return;
    if (memory_) api_->ReleaseMemoryInfo(memory_);
    if (session_) api_->ReleaseSession(session_);
    if (options_) api_->ReleaseSessionOptions(options_);
    if (env_) api_->ReleaseEnv(env_);
  }
  Policy(const Policy&) = delete;
  Policy& operator=(const Policy&) = delete;

  // io: the model's io.action_output for one observation ([1, N_obs] float32).
  std::vector<float> act(std::vector<float>& obs, size_t action_size) {
    const int64_t shape[2] = {1, static_cast<int64_t>(obs.size())};
    OrtValue* in = nullptr;
    OrtValue* out = nullptr;
    check(api_->CreateTensorWithDataAsOrtValue(memory_, obs.data(), obs.size() * sizeof(float), shape, 2,
                                               ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT, &in),
          "CreateTensorWithDataAsOrtValue");
    const char* in_names[1] = {input_.c_str()};
    const char* out_names[1] = {output_.c_str()};
    OrtStatus* status = api_->Run(session_, nullptr, in_names, &in, 1, out_names, 1, &out);
    api_->ReleaseValue(in);
    check(status, "running " + path_);
    OrtTensorTypeAndShapeInfo* info = nullptr;
    check(api_->GetTensorTypeAndShape(out, &info), "GetTensorTypeAndShape");
    ONNXTensorElementDataType type = ONNX_TENSOR_ELEMENT_DATA_TYPE_UNDEFINED;
    size_t count = 0;
    OrtStatus* s1 = api_->GetTensorElementType(info, &type);
    OrtStatus* s2 = s1 ? nullptr : api_->GetTensorShapeElementCount(info, &count);
    api_->ReleaseTensorTypeAndShapeInfo(info);
    check(s1, "GetTensorElementType");
    check(s2, "GetTensorShapeElementCount");
    if (type != ONNX_TENSOR_ELEMENT_DATA_TYPE_FLOAT || count != action_size) {
      api_->ReleaseValue(out);
      fail(path_ + ": output " + output_ + " is not " + std::to_string(action_size) + " float32 values (action.size)");
    }
    float* data = nullptr;
    check(api_->GetTensorMutableData(out, reinterpret_cast<void**>(&data)), "GetTensorMutableData");
    std::vector<float> action(data, data + count);
    api_->ReleaseValue(out);
    return action;
  }

 private:
  const OrtApi* api_ = nullptr;
  OrtEnv* env_ = nullptr;
  OrtSessionOptions* options_ = nullptr;
  OrtSession* session_ = nullptr;
  OrtMemoryInfo* memory_ = nullptr;
  std::string input_, output_, path_;

  void check(OrtStatus* status, const std::string& what) {
    if (!status) return;
    std::string message = api_->GetErrorMessage(status);
    api_->ReleaseStatus(status);
    fail("onnxruntime: " + what + ": " + message);
  }
};

// ----- observation.layout terms (observation.definitions) -----

enum class Term {
  KinematicComVelocity, SimulatedComVelocity, ComVelocityDifference, DesiredHorizontalVelocity, ControllerFlags,
  HorizontalVelocityDifference, PreviousSmoothedActions, SimulatedRootUp, SimulatedRootHeight,
  SimulatedRootAngularVelocity, SimulatedHingeAngles, SimulatedHingeVelocities, HingeAngleDifference,
  ReferenceComOffset, HeadingDifference,
  // per-body rows, by their quantity
  Position, Velocity, PositionDifference, VelocityDifference,
};

struct Row {
  std::string name;
  size_t start, size;
  Term term;
  int body;  // index into ragdoll.bodies for a per-body row, else -1
};

struct Clip {
  std::string name;
  bool cyclic;
  int num_frames;
  Vec3 cycle;                     // reference.clips[].cycle: (dx, dy, dyaw), float32 values
  std::vector<float> qpos, qvel;  // [num_frames][nq], [num_frames][nv]: float32 (reference.encoding)
};

// One step's intermediates (the test vectors' fields).
struct Step {
  std::vector<float> observation, action, smoothed_action, targets, ctrl;
  std::vector<double> reference_qpos, reference_qvel, qpos_after, qvel_after;
};

struct Start {
  std::vector<double> qpos, qvel;
  std::vector<float> initial_action;
};

// MuJoCo reports errors through a callback that by default exits after writing MUJOCO_LOG.TXT
// into the working folder; here it is one line on stderr instead.
void mujoco_error(const char* msg) {
  std::fprintf(stderr, "error: MuJoCo: %s\n", msg);
  std::exit(2);
}
void mujoco_warning(const char* msg) { std::fprintf(stderr, "warning: MuJoCo: %s\n", msg); }

class Runtime;

// One character's observation.quantities, read from a MuJoCo state whose kinematics
// (mj_kinematics, mj_comPos, mj_comVel) are current.
struct Character {
  std::vector<Vec3> body_pos, body_vel;
  std::array<double, 9> root_rot;
  Vec3 root_ang_vel, com, com_vel;
  double heading;
  std::vector<double> hinge_pos, hinge_vel;

  Character(const Runtime& rt, const mjData* d);

  // observation.quantities.character_frame
  Vec3 position(const Vec3& p) const { return row_times(sub(p, com), yaw_matrix(heading)); }
  Vec3 vector(const Vec3& v) const { return row_times(v, yaw_matrix(heading)); }
};

class Runtime {
 public:
  // trainer_precision: round the simulation state to float32 after every control step, as the
  // trainer does (physics.trainer_state_precision), to follow its trajectories longest.
  Runtime(const std::string& sidecar_path, bool trainer_precision)
      : side_(sidecar_path), trainer_precision_(trainer_precision) {
    Field s = side_.top();
    const std::string& path = side_.file;
    if (!s.has("format") || s["format"].v->type != json::Value::String || s["format"].str() != "physanim-jax policy" ||
        !s.has("version") || s["version"].v->type != json::Value::Number || s["version"].num() != 6)
      fail(path + ": not a version 6 physanim-jax sidecar");
    // reference.controller: this runtime plays the clips only
    const std::string& controller = s["reference"]["controller"]["name"].str();
    if (controller != "playback")
      fail(path + ": the policy was trained on the " + controller + " controller; this runtime plays clips (playback) only");
    // model, model_sha256: the ONNX file beside the sidecar, and the one it was written with.
    std::string onnx_path = sibling(path, s["model"].str());
    std::vector<unsigned char> model_bytes = read_bytes(onnx_path);
    model_sha256_ = s["model_sha256"].str();
    if (sha256::hex_digest(model_bytes) != model_sha256_) fail(onnx_path + ": its SHA-256 is not the sidecar's model_sha256");
    // io: the graph's input and the output that is the deterministic action.
    policy_ = std::make_unique<Policy>(model_bytes, s["io"]["input"].str(), s["io"]["action_output"].str(), onnx_path);

    // ragdoll.mjcf, with physics.timestep: the exact physics_dt, not the XML's 6 digits.
    const std::string& xml = s["ragdoll"]["mjcf"].str();
    mjVFS vfs;
    mj_defaultVFS(&vfs);
    mj_addBufferVFS(&vfs, "ragdoll.xml", xml.data(), static_cast<int>(xml.size()));
    char error[1024] = "";
    model_ = mj_loadXML("ragdoll.xml", &vfs, error, sizeof error);
    mj_deleteVFS(&vfs);
    if (!model_) {
      std::string why = error;  // MuJoCo's XML errors span lines: one line here
      std::replace(why.begin(), why.end(), '\n', ' ');
      while (!why.empty() && why.back() == ' ') why.pop_back();
      fail(path + ": ragdoll.mjcf does not compile: " + why);
    }
    model_->opt.timestep = s["timing"]["physics_dt"].num();
    model_->opt.disableflags |= mjDSBL_AUTORESET;
    substeps_ = static_cast<int>(s["timing"]["substeps"].integer());  // timing.substeps
    control_dt_ = s["timing"]["control_dt"].num();
    nq_ = model_->nq;
    nv_ = model_->nv;
    if (model_->njnt < 1 || model_->jnt_type[0] != mjJNT_FREE) fail(path + ": ragdoll.mjcf's first joint is not a free root");

    // ragdoll.bodies (observation.quantities.bodies): ids by name; the first is the root.
    Field bodies = s["ragdoll"]["bodies"];
    if (bodies.size() == 0) fail(path + ": ragdoll.bodies is empty");
    for (size_t k = 0; k < bodies.size(); ++k) {
      const std::string& name = bodies[k]["name"].str();
      int id = mj_name2id(model_, mjOBJ_BODY, name.c_str());
      if (id < 0) bodies[k]["name"].bad("no body " + name + " in ragdoll.mjcf");
      body_names_.push_back(name);
      body_ids_.push_back(id);
      mass_.push_back(bodies[k]["mass"].num());
    }
    mju_quat2Mat(root_rest_.data(), model_->qpos0 + 3);

    // action.layout: each action's qpos / qvel index, limits and gains. The indices, not the
    // layout's order: MuJoCo numbers joints depth first, which need not be the action order.
    Field act = s["action"];
    Field layout = act["layout"];
    n_act_ = layout.size();
    if (static_cast<size_t>(act["size"].integer()) != n_act_) act["size"].bad("is not the length of action.layout");
    if (static_cast<size_t>(model_->nu) != n_act_)  // ctrl[h] drives action.layout[h]
      fail(path + ": ragdoll.mjcf has " + std::to_string(model_->nu) + " actuators, action.layout " + std::to_string(n_act_) +
           " rows");
    for (size_t h = 0; h < n_act_; ++h) {
      Field a = layout[h];
      long qi = a["qpos_index"].integer(), vi = a["qvel_index"].integer();
      if (qi < 0 || qi >= nq_) a["qpos_index"].bad("outside qpos");
      if (vi < 0 || vi >= nv_) a["qvel_index"].bad("outside qvel");
      qpos_adr_.push_back(static_cast<int>(qi));
      dof_adr_.push_back(static_cast<int>(vi));
      lower_.push_back(static_cast<float>(a["lower"].num()));
      upper_.push_back(static_cast<float>(a["upper"].num()));
      feedforward_.push_back(static_cast<float>(a["kd"].num() / a["kp"].num()));  // kd / kp in float64, then float32
    }
    beta_ = static_cast<float>(act["smoothing"]["beta"].num());
    motor_ = act["motor"].str();
    if (motor_ != "absolute" && motor_ != "residual") act["motor"].bad("is neither \"absolute\" nor \"residual\"");
    residual_scale_ = static_cast<float>(act["residual_scale"].num());
    velocity_feedforward_ = act["velocity_feedforward"].boolean();  // action.servo's qdot_reference term

    // reference.clips: float32 values, recovered exactly by the cast (reference.encoding).
    Field clips = s["reference"]["clips"];
    for (size_t c = 0; c < clips.size(); ++c) {
      Field f = clips[c];
      Clip clip;
      clip.name = f["name"].str();
      clip.cyclic = f["cyclic"].boolean();
      clip.num_frames = static_cast<int>(f["num_frames"].integer());
      std::vector<double> cycle = f["cycle"].numbers(3);
      for (int i = 0; i < 3; ++i) clip.cycle[i] = static_cast<float>(cycle[i]);
      if (clip.num_frames < 2 || f["qpos"].size() != size_t(clip.num_frames) || f["qvel"].size() != size_t(clip.num_frames))
        f["num_frames"].bad("does not match its qpos and qvel frames (or is under 2)");
      for (int t = 0; t < clip.num_frames; ++t) {
        for (double x : f["qpos"][t].numbers(nq_)) clip.qpos.push_back(static_cast<float>(x));
        for (double x : f["qvel"][t].numbers(nv_)) clip.qvel.push_back(static_cast<float>(x));
      }
      clips_.push_back(std::move(clip));
    }
    if (clips_.empty()) fail(path + ": reference.clips is empty");

    // observation.layout: each row's term (observation.definitions), checked here once.
    n_obs_ = static_cast<size_t>(s["observation"]["size"].integer());
    Field rows = s["observation"]["layout"];
    for (size_t r = 0; r < rows.size(); ++r) layout_.push_back(parse_row(rows[r]));
  }

  ~Runtime() {
    if (model_) mj_deleteModel(model_);
  }
  Runtime(const Runtime&) = delete;
  Runtime& operator=(const Runtime&) = delete;

  double control_dt() const { return control_dt_; }
  int nq() const { return nq_; }
  size_t num_clips() const { return clips_.size(); }
  const std::string& model_sha256() const { return model_sha256_; }
  const std::vector<Row>& layout() const { return layout_; }

  void check_start(size_t clip, long start_frame) const {
    if (clip >= clips_.size())
      fail("clip " + std::to_string(clip) + " does not exist: there are " + std::to_string(clips_.size()) + " clips");
    // reference.playback.start: any frame 0 .. num_frames - 2
    if (start_frame < 0 || start_frame > clips_[clip].num_frames - 2)
      fail("start frame " + std::to_string(start_frame) + " is outside clip " + std::to_string(clip) + "'s starts 0.." +
           std::to_string(clips_[clip].num_frames - 2));
  }

  // Each control step from the clip's start frame, in step_order (the test vectors' fields;
  // qpos/qvel "after" the physics); `first` gets the start.
  std::vector<Step> steps(size_t clip, int start_frame, long count, Start* first) {
    check_start(clip, start_frame);
    mjData* sim_data = mj_makeData(model_);
    mjData* ref_data = mj_makeData(model_);
    if (!sim_data || !ref_data) fail("MuJoCo could not allocate mjData");
    int frame = start_frame;
    Vec3 offset = {0.0, 0.0, 0.0};
    // start: the simulated ragdoll in the reference pose; y = action.initial_action.
    std::vector<double> qpos, qvel;
    Character ref = reference(ref_data, clip, frame, offset, qpos, qvel);
    for (int i = 0; i < nq_; ++i) sim_data->qpos[i] = trainer_precision_ ? static_cast<float>(qpos[i]) : qpos[i];
    for (int i = 0; i < nv_; ++i) sim_data->qvel[i] = trainer_precision_ ? static_cast<float>(qvel[i]) : qvel[i];
    std::vector<float> y = initial_action(qpos);
    const double flags[2] = {0.0, 0.0};  // observation.quantities.controller_flags
    std::vector<float> obs = observe(ref, ref, qvel.data(), flags, y);  // the first observation: ref for both
    if (first) {
      first->qpos.assign(sim_data->qpos, sim_data->qpos + nq_);
      first->qvel.assign(sim_data->qvel, sim_data->qvel + nv_);
      first->initial_action = y;
    }
    std::vector<Step> out;
    out.reserve(static_cast<size_t>(std::max(0L, count)));
    for (long t = 0; t < count; ++t) {
      Step st;
      st.action = policy_->act(obs, n_act_);  // act
      advance(clip, frame, offset);           // advance the reference
      std::vector<double> ref_qpos, ref_qvel;
      ref = reference(ref_data, clip, frame, offset, ref_qpos, ref_qvel);
      st.observation = obs;
      // smooth (action.smoothing), in float32: y = beta * clip(a, -1, 1) + (1 - beta) * y
      for (size_t h = 0; h < n_act_; ++h) {
        float a = std::min(std::max(st.action[h], -1.0f), 1.0f);
        y[h] = beta_ * a + (1.0f - beta_) * y[h];
      }
      st.smoothed_action = y;
      st.targets = targets(y, ref_qpos);  // targets
      st.ctrl = st.targets;
      if (velocity_feedforward_)  // action.servo with qdot_reference
        for (size_t h = 0; h < n_act_; ++h) st.ctrl[h] = st.ctrl[h] + feedforward_[h] * static_cast<float>(ref_qvel[dof_adr_[h]]);
      for (size_t h = 0; h < n_act_; ++h) sim_data->ctrl[h] = st.ctrl[h];
      for (int k = 0; k < substeps_; ++k) mj_step(model_, sim_data);  // physics
      kinematics(sim_data);                                            // kinematics at the new state
      Character sim(*this, sim_data);  // before the rounding below, as runtime.py reads it
      if (trainer_precision_) {         // physics.trainer_state_precision
        round_to_float(sim_data->qpos, nq_);
        round_to_float(sim_data->qvel, nv_);
        round_to_float(sim_data->act, model_->na);
        round_to_float(sim_data->qacc_warmstart, nv_);
      }
      obs = observe(sim, ref, ref_qvel.data(), flags, y);  // observe
      st.reference_qpos = std::move(ref_qpos);
      st.reference_qvel = std::move(ref_qvel);
      st.qpos_after.assign(sim_data->qpos, sim_data->qpos + nq_);
      st.qvel_after.assign(sim_data->qvel, sim_data->qvel + nv_);
      out.push_back(std::move(st));
    }
    mj_deleteData(sim_data);
    mj_deleteData(ref_data);
    return out;
  }

  friend struct Character;

 private:
  Document side_;
  bool trainer_precision_;
  std::string model_sha256_;
  std::unique_ptr<Policy> policy_;
  mjModel* model_ = nullptr;
  int substeps_ = 0, nq_ = 0, nv_ = 0;
  double control_dt_ = 0.0;
  std::vector<std::string> body_names_;
  std::vector<int> body_ids_;
  std::vector<double> mass_;
  std::array<double, 9> root_rest_;
  size_t n_act_ = 0, n_obs_ = 0;
  std::vector<int> qpos_adr_, dof_adr_;
  std::vector<float> lower_, upper_, feedforward_;
  float beta_ = 0.0f, residual_scale_ = 0.0f;
  std::string motor_;
  bool velocity_feedforward_ = false;
  std::vector<Clip> clips_;
  std::vector<Row> layout_;

  static void round_to_float(mjtNum* x, int n) {
    for (int i = 0; i < n; ++i) x[i] = static_cast<float>(x[i]);
  }

  Row parse_row(const Field& f) const {
    static const std::pair<const char*, Term> shared[] = {
        {"kinematic_com_velocity", Term::KinematicComVelocity},
        {"simulated_com_velocity", Term::SimulatedComVelocity},
        {"com_velocity_difference", Term::ComVelocityDifference},
        {"desired_horizontal_velocity", Term::DesiredHorizontalVelocity},
        {"controller_flags", Term::ControllerFlags},
        {"horizontal_velocity_difference", Term::HorizontalVelocityDifference},
        {"previous_smoothed_actions", Term::PreviousSmoothedActions},
        {"simulated_root_up", Term::SimulatedRootUp},
        {"simulated_root_height", Term::SimulatedRootHeight},
        {"simulated_root_angular_velocity", Term::SimulatedRootAngularVelocity},
        {"simulated_hinge_angles", Term::SimulatedHingeAngles},
        {"simulated_hinge_velocities", Term::SimulatedHingeVelocities},
        {"hinge_angle_difference", Term::HingeAngleDifference},
        {"reference_com_offset", Term::ReferenceComOffset},
        {"heading_difference", Term::HeadingDifference},
    };
    static const std::pair<const char*, Term> per_body[] = {
        {"position", Term::Position},
        {"velocity", Term::Velocity},
        {"position_difference", Term::PositionDifference},
        {"velocity_difference", Term::VelocityDifference},
    };
    Row row;
    row.name = f["name"].str();
    row.start = static_cast<size_t>(f["start"].integer());
    row.size = static_cast<size_t>(f["size"].integer());
    row.body = -1;
    bool known = false;
    if (f["body"].is_null()) {
      for (const auto& p : shared)
        if (row.name == p.first) row.term = p.second, known = true;
      if (!known) f["name"].bad("no observation term " + row.name + " in this runtime");
    } else {
      const std::string& body = f["body"].str();
      auto it = std::find(body_names_.begin(), body_names_.end(), body);
      if (it == body_names_.end()) f["body"].bad("not one of ragdoll.bodies");
      row.body = static_cast<int>(it - body_names_.begin());
      const std::string& quantity = f["quantity"].str();
      for (const auto& p : per_body)
        if (quantity == p.first) row.term = p.second, known = true;
      if (!known) f["quantity"].bad("no per-body quantity " + quantity + " in this runtime");
    }
    size_t expected = 3;
    switch (row.term) {
      case Term::DesiredHorizontalVelocity: case Term::ControllerFlags: case Term::HorizontalVelocityDifference:
      case Term::HeadingDifference: expected = 2; break;
      case Term::SimulatedRootHeight: expected = 1; break;
      case Term::PreviousSmoothedActions: case Term::SimulatedHingeAngles: case Term::SimulatedHingeVelocities:
      case Term::HingeAngleDifference: expected = n_act_; break;
      default: break;
    }
    if (row.size != expected)
      f["size"].bad("is " + std::to_string(row.size) + ", the term has " + std::to_string(expected) + " values");
    if (row.start + row.size > n_obs_) f["start"].bad("the row ends past observation.size");
    return row;
  }

  // ----- reference.playback -----

  // reference.playback.frame: (qpos, qvel) at the frame, the root moved by the SE(2) offset.
  void reference_pose(size_t clip, int frame, const Vec3& offset, std::vector<double>& qpos, std::vector<double>& qvel) const {
    const Clip& c = clips_[clip];
    qpos.assign(c.qpos.begin() + size_t(frame) * nq_, c.qpos.begin() + size_t(frame + 1) * nq_);
    qvel.assign(c.qvel.begin() + size_t(frame) * nv_, c.qvel.begin() + size_t(frame + 1) * nv_);
    double x = offset[0], y = offset[1], yaw = offset[2];
    double cs = std::cos(yaw), sn = std::sin(yaw);
    double p0 = qpos[0], p1 = qpos[1];
    qpos[0] = (cs * p0 + -sn * p1) + x;
    qpos[1] = (sn * p0 + cs * p1) + y;
    const double turn[4] = {std::cos(0.5 * yaw), 0.0, 0.0, std::sin(0.5 * yaw)};
    std::array<double, 4> q = quat_mul(turn, &qpos[3]);
    std::copy(q.begin(), q.end(), qpos.begin() + 3);
    double v0 = qvel[0], v1 = qvel[1];
    qvel[0] = cs * v0 + -sn * v1;
    qvel[1] = sn * v0 + cs * v1;
  }

  // reference.playback.step: one frame on; a cyclic clip wraps and carries its root forward.
  void advance(size_t clip, int& frame, Vec3& offset) const {
    const Clip& c = clips_[clip];
    int next = frame + 1;
    if (c.cyclic && next >= c.num_frames - 1) {
      double dx = c.cycle[0], dy = c.cycle[1], dyaw = c.cycle[2];
      double x = offset[0], y = offset[1], yaw = offset[2];
      double cs = std::cos(yaw), sn = std::sin(yaw);
      frame = 0;
      offset = {x + cs * dx - sn * dy, y + sn * dx + cs * dy, yaw + dyaw};
      return;
    }
    frame = std::min(next, c.num_frames - 1);
  }

  // ----- observation.layout -----

  // The observation [N_obs]: each layout row's term (observation.definitions) at its start,
  // computed in float64 and stored as float32.
  std::vector<float> observe(const Character& sim, const Character& ref, const double* desired, const double* flags,
                             const std::vector<float>& y) const {
    const Vec3 desired_ref = ref.vector({desired[0], desired[1], 0.0});
    std::vector<float> obs(n_obs_, 0.0f);
    std::vector<double> value;
    auto put3 = [&](const Vec3& v) { value.assign(v.begin(), v.end()); };
    for (const Row& row : layout_) {
      value.clear();
      const int k = row.body;
      switch (row.term) {
        case Term::KinematicComVelocity: put3(ref.vector(ref.com_vel)); break;
        case Term::SimulatedComVelocity: put3(sim.vector(sim.com_vel)); break;
        case Term::ComVelocityDifference: put3(sub(ref.vector(ref.com_vel), sim.vector(sim.com_vel))); break;
        case Term::DesiredHorizontalVelocity: value = {desired_ref[0], desired_ref[1]}; break;
        case Term::ControllerFlags: value = {flags[0], flags[1]}; break;
        case Term::HorizontalVelocityDifference: {
          Vec3 v = sim.vector(sim.com_vel);
          value = {desired_ref[0] - v[0], desired_ref[1] - v[1]};
          break;
        }
        case Term::PreviousSmoothedActions: value.assign(y.begin(), y.end()); break;
        case Term::SimulatedRootUp:  // R_root^T [0, 0, 1]: the root matrix's last row
          value = {sim.root_rot[6], sim.root_rot[7], sim.root_rot[8]};
          break;
        case Term::SimulatedRootHeight: value = {sim.body_pos[0][2]}; break;
        case Term::SimulatedRootAngularVelocity: put3(sim.vector(sim.root_ang_vel)); break;
        case Term::SimulatedHingeAngles: value = sim.hinge_pos; break;
        case Term::SimulatedHingeVelocities: value = sim.hinge_vel; break;
        case Term::HingeAngleDifference:
          for (size_t h = 0; h < n_act_; ++h) value.push_back(ref.hinge_pos[h] - sim.hinge_pos[h]);
          break;
        case Term::ReferenceComOffset: put3(sim.position(ref.com)); break;
        case Term::HeadingDifference: {
          double d = ref.heading - sim.heading;
          value = {std::sin(d), std::cos(d)};
          break;
        }
        // per-body rows (character frames: each character its own)
        case Term::Position: put3(sim.position(sim.body_pos[k])); break;
        case Term::Velocity: put3(sim.vector(sim.body_vel[k])); break;
        case Term::PositionDifference: put3(sub(ref.position(ref.body_pos[k]), sim.position(sim.body_pos[k]))); break;
        case Term::VelocityDifference: put3(sub(ref.vector(ref.body_vel[k]), sim.vector(sim.body_vel[k]))); break;
      }
      for (size_t i = 0; i < row.size; ++i) obs[row.start + i] = static_cast<float>(value[i]);
    }
    return obs;
  }

  // ----- action -----

  // action.initial_action (float32).
  std::vector<float> initial_action(const std::vector<double>& ref_qpos) const {
    std::vector<float> y(n_act_, 0.0f);
    if (motor_ == "absolute")
      for (size_t h = 0; h < n_act_; ++h) {
        float mid = 0.5f * (lower_[h] + upper_[h]), half = 0.5f * (upper_[h] - lower_[h]);
        float v = (static_cast<float>(ref_qpos[qpos_adr_[h]]) - mid) / half;
        y[h] = std::min(std::max(v, -1.0f), 1.0f);
      }
    return y;
  }

  // action.targets (float32, as the trainer computes them).
  std::vector<float> targets(const std::vector<float>& y, const std::vector<double>& ref_qpos) const {
    std::vector<float> out(n_act_);
    for (size_t h = 0; h < n_act_; ++h) {
      if (motor_ == "absolute") {
        out[h] = 0.5f * (lower_[h] + upper_[h]) + y[h] * 0.5f * (upper_[h] - lower_[h]);
      } else {
        float t = static_cast<float>(ref_qpos[qpos_adr_[h]]) + residual_scale_ * y[h];
        out[h] = std::min(std::max(t, lower_[h]), upper_[h]);
      }
    }
    return out;
  }

  // ----- step_order -----

  void kinematics(mjData* d) const {
    mj_kinematics(model_, d);
    mj_comPos(model_, d);
    mj_comVel(model_, d);
  }

  Character reference(mjData* d, size_t clip, int frame, const Vec3& offset, std::vector<double>& qpos,
                      std::vector<double>& qvel) const {
    reference_pose(clip, frame, offset, qpos, qvel);
    std::copy(qpos.begin(), qpos.end(), d->qpos);
    std::copy(qvel.begin(), qvel.end(), d->qvel);
    kinematics(d);
    return Character(*this, d);
  }
};

Character::Character(const Runtime& rt, const mjData* d) {
  const mjModel* m = rt.model_;
  const size_t n = rt.body_ids_.size();
  // body_position: the body frame origins (xpos); root_rotation: xmat of the root.
  for (size_t k = 0; k < n; ++k) {
    const mjtNum* p = d->xpos + 3 * rt.body_ids_[k];
    body_pos.push_back({p[0], p[1], p[2]});
  }
  std::copy(d->xmat + 9 * rt.body_ids_[0], d->xmat + 9 * rt.body_ids_[0] + 9, root_rot.begin());
  // body_velocity: world linear velocity at each body's origin (mj_objectVelocity, XBODY);
  // com_velocity uses the velocity at each body's centre of mass (BODY: the inertial frame).
  std::vector<Vec3> body_com_vel;
  for (size_t k = 0; k < n; ++k) {
    mjtNum vel[6];
    mj_objectVelocity(m, d, mjOBJ_XBODY, rt.body_ids_[k], vel, 0);
    body_vel.push_back({vel[3], vel[4], vel[5]});
    if (k == 0) root_ang_vel = {vel[0], vel[1], vel[2]};  // root_angular_velocity (world)
    mj_objectVelocity(m, d, mjOBJ_BODY, rt.body_ids_[k], vel, 0);
    body_com_vel.push_back({vel[3], vel[4], vel[5]});
  }
  // com, com_velocity: mass-weighted over ragdoll.bodies[].mass (the MJCF's masses).
  double total = 0.0;
  for (double mk : rt.mass_) total += mk;
  com = {0.0, 0.0, 0.0};
  com_vel = {0.0, 0.0, 0.0};
  for (size_t k = 0; k < n; ++k) {
    const double w = rt.mass_[k] / total;
    const mjtNum* c = d->xipos + 3 * rt.body_ids_[k];
    for (int i = 0; i < 3; ++i) {
      com[i] += w * c[i];
      com_vel[i] += w * body_com_vel[k][i];
    }
  }
  // heading: the root's yaw relative to its rest rotation (qpos0's root quaternion):
  // atan2(R[1, 0], R[0, 0]) of R = R_root R_rest^T.
  const auto& r = root_rot;
  const auto& q = rt.root_rest_;
  const double r10 = r[3] * q[0] + r[4] * q[1] + r[5] * q[2];
  const double r00 = r[0] * q[0] + r[1] * q[1] + r[2] * q[2];
  heading = std::atan2(r10, r00);
  // hinge_angles, hinge_velocities: qpos / qvel at each action's joint.
  for (size_t h = 0; h < rt.n_act_; ++h) {
    hinge_pos.push_back(d->qpos[rt.qpos_adr_[h]]);
    hinge_vel.push_back(d->qvel[rt.dof_adr_[h]]);
  }
}

// ----- --check: the test vectors (physanim export --vectors) -----

// max |mine - theirs| in float64; NaN (a diverged value) counts as off, and so does a length
// mismatch (reported as infinity with its own wording).
template <typename T>
double max_error(const std::vector<T>& mine, const std::vector<double>& theirs) {
  if (mine.size() != theirs.size()) return INFINITY;
  double e = 0.0;
  for (size_t i = 0; i < mine.size(); ++i) {
    double d = std::fabs(static_cast<double>(mine[i]) - theirs[i]);
    if (std::isnan(d)) return NAN;
    e = std::max(e, d);
  }
  return e;
}

std::string format(const char* fmt, double x) {
  char buf[64];
  std::snprintf(buf, sizeof buf, fmt, x);
  return buf;
}

// Compare the runtime with test vectors, step by step: the quantities over their tolerance per
// step, as lines (empty: the port agrees). Runtime.check in runtime.py, line for line.
std::vector<std::string> check(Runtime& rt, const std::string& vectors_path) {
  Document doc(vectors_path);
  Field v = doc.top();
  if (!v.has("format") || v["format"].v->type != json::Value::String || v["format"].str() != "physanim-jax test vectors" ||
      !v.has("version") || v["version"].v->type != json::Value::Number || v["version"].num() != 1)
    fail(vectors_path + ": not version 1 physanim-jax test vectors");
  if (v["model_sha256"].is_null() || v["model_sha256"].str() != rt.model_sha256())
    fail(vectors_path + ": made for another model (its model_sha256 is not the sidecar's)");
  if (v["clip_index"].integer() < 0) v["clip_index"].bad("is negative");
  size_t clip = static_cast<size_t>(v["clip_index"].integer());
  long start_frame = v["start_frame"].integer();
  long count = v["steps"].integer();
  Field rows = v["rows"];
  if (rows.size() != static_cast<size_t>(std::max(0L, count)))
    fail(vectors_path + ": has " + std::to_string(rows.size()) + " rows for " + std::to_string(count) + " steps");
  rt.check_start(clip, start_frame);
  Start first;
  std::vector<Step> trace = rt.steps(clip, static_cast<int>(start_frame), count, &first);

  std::vector<std::string> failures;
  std::vector<double> initial = v["initial_action"].numbers();
  for (double& x : initial) x = static_cast<float>(x);  // compared as float32, exactly
  double e0 = max_error(first.initial_action, initial);
  if (!(e0 <= 0.0)) failures.push_back("start: initial_action differs");

  struct Quantity {
    const char* name;
    const char* kind;  // its tolerance
  };
  static const Quantity fields[] = {{"action", "action"},           {"smoothed_action", "action"}, {"targets", "ctrl"},
                                    {"ctrl", "ctrl"},               {"reference_qpos", "qpos"},    {"reference_qvel", "qvel"},
                                    {"qpos_after", "qpos"},         {"qvel_after", "qvel"}};
  for (size_t t = 0; t < trace.size(); ++t) {
    Field row = rows[t];
    const Step& mine = trace[t];
    Field tol = row["tolerance"];
    std::vector<std::string> bad;
    auto compare = [&](const std::string& label, double error, double tolerance) {
      if (!(error <= tolerance))  // NaN is off too
        bad.push_back(label + " off by " + format("%.2e", error) + " (tolerance " + format("%.1e", tolerance) + ")");
    };
    for (const Quantity& q : fields) {
      std::vector<double> theirs = row[q.name].numbers();
      double error = 0.0;
      const std::string name = q.name;
      if (name == "action") error = max_error(mine.action, theirs);
      else if (name == "smoothed_action") error = max_error(mine.smoothed_action, theirs);
      else if (name == "targets") error = max_error(mine.targets, theirs);
      else if (name == "ctrl") error = max_error(mine.ctrl, theirs);
      else if (name == "reference_qpos") error = max_error(mine.reference_qpos, theirs);
      else if (name == "reference_qvel") error = max_error(mine.reference_qvel, theirs);
      else if (name == "qpos_after") error = max_error(mine.qpos_after, theirs);
      else error = max_error(mine.qvel_after, theirs);
      compare(name, error, tol[q.kind].num());
    }
    const double obs_tol = tol["observation"].num();
    for (const Row& item : rt.layout()) {
      std::vector<float> part(mine.observation.begin() + item.start, mine.observation.begin() + item.start + item.size);
      compare("observation " + item.name, max_error(part, row["observation"][item.name].numbers()), obs_tol);
    }
    if (!bad.empty()) {
      std::string line = "step " + std::to_string(row["step"].integer()) + ": ";
      for (size_t i = 0; i < bad.size() && i < 3; ++i) line += (i ? "; " : "") + bad[i];
      if (bad.size() > 3) line += "; and " + std::to_string(bad.size() - 3) + " more";
      failures.push_back(line);
    }
  }
  return failures;
}

// ----- --out -----

// qpos [T + 1, nq] as a NumPy .npy file (float64, C order), what runtime.py's --out writes.
void write_npy(const std::string& path, const std::vector<std::vector<double>>& rows, int nq) {
  std::string header = "{'descr': '<f8', 'fortran_order': False, 'shape': (" + std::to_string(rows.size()) + ", " +
                       std::to_string(nq) + "), }";
  // NPY 1.0: magic, version, a 2-byte little-endian header length; the header padded with
  // spaces to a multiple of 64 bytes, ending in '\n'.
  size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header += '\n';
  std::ofstream f(path, std::ios::binary);
  if (!f) fail(path + ": cannot be written");
  f.write("\x93NUMPY\x01\x00", 8);
  const unsigned char len[2] = {static_cast<unsigned char>(header.size() & 0xFF), static_cast<unsigned char>(header.size() >> 8)};
  f.write(reinterpret_cast<const char*>(len), 2);
  f.write(header.data(), static_cast<std::streamsize>(header.size()));
  for (const auto& r : rows)
    f.write(reinterpret_cast<const char*>(r.data()), static_cast<std::streamsize>(r.size() * sizeof(double)));
  if (!f) fail(path + ": cannot be written");
}

// qpos as CSV: one line per control step, nq values at full precision (%.17g reads back exactly).
void write_csv(const std::string& path, const std::vector<std::vector<double>>& rows) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  if (!f) fail(path + ": cannot be written");
  for (const auto& r : rows)
    for (size_t i = 0; i < r.size(); ++i) std::fprintf(f, "%.17g%c", r[i], i + 1 < r.size() ? ',' : '\n');
  if (std::fclose(f) != 0) fail(path + ": cannot be written");
}

// A float rounded to 4 decimals, written as Python's round(x, 4) prints it (0.5 -> "0.5").
std::string short_float(double x) {
  std::string s = format("%.4f", x);
  while (s.size() > 1 && s.back() == '0' && s[s.size() - 2] != '.') s.pop_back();
  return s;
}

const char* kUsage =
    "usage: runtime policy.json [--clip N] [--start-frame N] [--seconds S] [--float64] [--out qpos.npy|qpos.csv]\n"
    "               [--check vectors.json]\n"
    "Run an exported physanim-jax policy closed loop on MuJoCo (a port of examples/engine_runtime/runtime.py).\n"
    "  --clip N          the sidecar's reference clip (default 0)\n"
    "  --start-frame N   its start frame (default 0)\n"
    "  --seconds S       simulated time (default 4)\n"
    "  --float64         keep the state in float64 (not the trainer's float32)\n"
    "  --out PATH        write the simulated qpos [T + 1, nq] here: .npy (float64), anything else CSV\n"
    "  --check VECTORS   compare with test vectors (physanim export --vectors); exit 1 if off\n";

struct Args {
  std::string sidecar, out, check;
  long clip = 0, start_frame = 0;
  double seconds = 4.0;
  bool float64 = false;
};

long parse_long(const std::string& option, const std::string& text) {
  char* end = nullptr;
  errno = 0;
  long x = std::strtol(text.c_str(), &end, 10);
  if (text.empty() || *end || errno) fail(option + ": expected an integer, got '" + text + "'");
  return x;
}

double parse_double(const std::string& option, const std::string& text) {
  char* end = nullptr;
  errno = 0;
  double x = std::strtod(text.c_str(), &end);
  if (text.empty() || *end || errno || !std::isfinite(x)) fail(option + ": expected a number, got '" + text + "'");
  return x;
}

Args parse_args(int argc, char** argv) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    std::string arg = argv[i], value;
    if (arg == "-h" || arg == "--help") {
      std::fputs(kUsage, stdout);
      std::exit(0);
    }
    if (arg.rfind("--", 0) == 0) {
      if (arg == "--float64") {
        a.float64 = true;
        continue;
      }
      size_t eq = arg.find('=');
      if (eq != std::string::npos) {
        value = arg.substr(eq + 1);
        arg = arg.substr(0, eq);
      } else if (i + 1 < argc) {
        value = argv[++i];
      } else {
        fail(arg + ": expected a value");
      }
      if (arg == "--clip") a.clip = parse_long(arg, value);
      else if (arg == "--start-frame") a.start_frame = parse_long(arg, value);
      else if (arg == "--seconds") a.seconds = parse_double(arg, value);
      else if (arg == "--out") a.out = value;
      else if (arg == "--check") a.check = value;
      else fail("unknown option " + arg + " (see --help)");
    } else if (a.sidecar.empty()) {
      a.sidecar = arg;
    } else {
      fail("unexpected argument " + arg + " (see --help)");
    }
  }
  if (a.sidecar.empty()) fail("the sidecar policy.json is required (see --help)");
  if (a.seconds < 0) fail("--seconds: must not be negative");
  return a;
}

int run(int argc, char** argv) {
  Args args = parse_args(argc, argv);
  mju_user_error = mujoco_error;
  mju_user_warning = mujoco_warning;
  Runtime rt(args.sidecar, !args.float64);
  if (!args.check.empty()) {
    std::vector<std::string> failures = check(rt, args.check);
    for (size_t i = 0; i < failures.size() && i < 20; ++i) std::printf("%s\n", failures[i].c_str());
    if (failures.empty()) std::printf("matches the test vectors\n");
    else std::printf("%zu step(s) off the test vectors\n", failures.size());
    return failures.empty() ? 0 : 1;
  }
  if (args.clip < 0) fail("--clip: must not be negative");
  rt.check_start(static_cast<size_t>(args.clip), args.start_frame);
  // round half to even, as Python's round()
  const long steps = static_cast<long>(std::nearbyint(args.seconds / rt.control_dt()));
  Start first;
  std::vector<Step> trace = rt.steps(static_cast<size_t>(args.clip), static_cast<int>(args.start_frame), steps, &first);
  std::vector<std::vector<double>> qpos = {first.qpos};
  for (const Step& s : trace) qpos.push_back(s.qpos_after);
  if (!args.out.empty()) {
    const std::string& o = args.out;
    if (o.size() >= 4 && o.compare(o.size() - 4, 4, ".npy") == 0) write_npy(o, qpos, rt.nq());
    else write_csv(o, qpos);
  }
  const std::vector<double>& last = qpos.back();
  std::printf("%ld control steps; final root position [%s, %s, %s]\n", steps, short_float(last[0]).c_str(),
              short_float(last[1]).c_str(), short_float(last[2]).c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  try {
    return run(argc, argv);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  }
}
