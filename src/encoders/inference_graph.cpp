#include "inference_graph.h"

#include <dnnl.hpp>
#include <torch/torch.h>

#include <algorithm>
#include <map>
#include <mutex>
#include <stdexcept>
#include <string>
#include <unordered_map>

namespace ile::encoders {

using dnnl::memory;

struct InferenceGraph::PostOp {
  bool sum = false;  // else an elementwise op
  dnnl::algorithm algorithm = dnnl::algorithm::undef;
  float alpha = 0;
  float beta = 0;
};

namespace {

using PostOp = InferenceGraph::PostOp;

memory::dims pair(at::IntArrayRef values) { return {values[0], values[1]}; }

}  // namespace

struct InferenceGraph::Node {
  enum class Kind { input, conv, max_pool, pooled };
  Kind kind = Kind::input;
  Value source = -1;
  // conv: OIHW weights and bias with the BatchNorm folded in; conv and pooling: window geometry.
  torch::Tensor weight;
  torch::Tensor bias;
  memory::dims kernel, stride, padding, dilation;
  int64_t groups = 1;
  bool normalized = false;
  Value accumulator = -1;  // summed into this conv's output, in the accumulator's memory
  std::vector<PostOp> post_ops;
  // Liveness: the last operation that reads this value, and whether a later conv took over its memory.
  Value last_reader = -1;
  bool absorbed = false;

  bool activated() const {
    return std::any_of(post_ops.begin(), post_ops.end(), [](const PostOp& op) { return !op.sum; });
  }
};

namespace {

using Node = InferenceGraph::Node;
using Value = InferenceGraph::Value;

memory::desc plain_desc(const memory::dims& dims, memory::format_tag tag) {
  return memory::desc(dims, memory::data_type::f32, tag);
}

// The traced graph made into oneDNN primitives for one input shape: every value's memory, with values that are
// dead by the time another is made sharing a buffer.
class CompiledGraph {
 public:
  CompiledGraph(std::vector<Node> nodes, Value output) : nodes_(std::move(nodes)), output_(output) {}

  torch::Tensor operator()(const torch::Tensor& images) {
    const bool channels_last = !images.is_contiguous() && images.is_contiguous(at::MemoryFormat::ChannelsLast);
    const torch::Tensor x = channels_last ? images : images.contiguous();
    const std::vector<int64_t> key{x.size(0), x.size(1), x.size(2), x.size(3), channels_last};
    const std::lock_guard<std::mutex> lock(mutex_);
    auto plan = plans_.find(key);
    if (plan == plans_.end()) {
      // Each plan holds its activation buffers (88 MB for MobileNetV2, 32 images of 128 px), and every partial
      // last batch is a new shape: only the most recently used plans are kept.
      if (plans_.size() == kMaxPlans) {
        plans_.erase(std::min_element(plans_.begin(), plans_.end(), [](const auto& a, const auto& b) {
          return a.second.last_use < b.second.last_use;
        }));
      }
      const memory::desc images_desc = plain_desc({key[0], key[1], key[2], key[3]},
                                                  channels_last ? memory::format_tag::nhwc : memory::format_tag::nchw);
      plan = plans_.emplace(key, make_plan(images_desc)).first;
    }
    plan->second.last_use = ++calls_;
    const memory::dims output_dims = plan->second.output.get_desc().dims();
    torch::Tensor out = torch::empty({output_dims[0], output_dims[1]});
    plan->second.images.set_data_handle(x.data_ptr());
    plan->second.output.set_data_handle(out.data_ptr());
    for (Step& step : plan->second.steps) step.primitive.execute(stream_, step.arguments);
    stream_.wait();
    return out;
  }

 private:
  struct Step {
    dnnl::primitive primitive;
    bool reorder = false;  // arguments FROM and TO, else SRC and DST
    Value from = -1;       // value read: a node, or images_value()
    Value to = -1;         // value written: a node, or output_value()
    std::unordered_map<int, memory> arguments;
  };
  struct Plan {
    std::vector<Step> steps;
    memory images;  // handles set per call
    memory output;
    std::vector<torch::Tensor> buffers;
    uint64_t last_use = 0;
  };
  static constexpr std::size_t kMaxPlans = 4;

  // Buffers assigned greedily in execution order: a value takes a free buffer and frees its operands' buffers
  // after their last reader; a conv with an accumulator writes into the accumulator's buffer.
  class Buffers {
   public:
    int take(std::size_t bytes) {
      for (std::size_t i = 0; i < bytes_.size(); ++i) {
        if (!busy_[i]) {
          busy_[i] = true;
          bytes_[i] = std::max(bytes_[i], bytes);
          return int(i);
        }
      }
      bytes_.push_back(bytes);
      busy_.push_back(true);
      return int(bytes_.size() - 1);
    }
    void release(int buffer) { busy_[buffer] = false; }
    std::vector<torch::Tensor> allocate() const {
      std::vector<torch::Tensor> buffers;
      for (const std::size_t bytes : bytes_) buffers.push_back(torch::empty({int64_t(bytes)}, torch::kUInt8));
      return buffers;
    }

   private:
    std::vector<std::size_t> bytes_;
    std::vector<bool> busy_;
  };

  // Step operands beyond the nodes: the caller's images and output tensor.
  Value images_value() const { return Value(nodes_.size()); }
  Value output_value() const { return Value(nodes_.size()) + 1; }

  Plan make_plan(const memory::desc& images_desc) const {
    const int count = int(nodes_.size());
    Plan plan;
    plan.images = memory(images_desc, engine_, DNNL_MEMORY_NONE);
    std::vector<memory::desc> descs(count);
    std::vector<int> buffer_of(count, -1);  // -1: the caller's images
    Buffers buffers;
    std::vector<Step> steps;
    const auto release_operands = [&](Value reader, std::initializer_list<Value> operands) {
      for (const Value v : operands)
        if (v >= 0 && nodes_[v].last_reader == reader && !nodes_[v].absorbed && buffer_of[v] >= 0)
          buffers.release(buffer_of[v]);
    };
    const auto output_buffer = [&](Value v, const memory::desc& desc) {
      descs[v] = desc;
      buffer_of[v] = buffers.take(desc.get_size());
    };

    for (Value v = 1; v < count; ++v) {
      const Node& node = nodes_[v];
      const bool reads_images = node.source == 0 && descs[0].is_zero();
      memory::desc source_desc = reads_images ? images_desc : descs[node.source];
      const memory::dims source_dims = source_desc.dims();
      if (node.kind == Node::Kind::conv) {
        const int64_t out_channels = node.weight.size(0);
        memory::dims out_dims{source_dims[0], out_channels};
        for (int axis = 0; axis < 2; ++axis) {
          const int64_t extent = (node.kernel[axis] - 1) * node.dilation[axis] + 1;
          out_dims.push_back((source_dims[2 + axis] + 2 * node.padding[axis] - extent) / node.stride[axis] + 1);
        }
        memory::dims weight_dims{out_channels, node.weight.size(1), node.kernel[0], node.kernel[1]};
        if (node.groups > 1) {
          weight_dims[0] /= node.groups;
          weight_dims.insert(weight_dims.begin(), node.groups);
        }
        const auto any = memory::format_tag::any;
        // Layouts left to oneDNN (nhwc or blocked, for this CPU); measured alike here.
        const memory::desc dst_desc =
            node.accumulator >= 0 ? descs[node.accumulator] : memory::desc(out_dims, memory::data_type::f32, any);
        const memory::desc src_desc = reads_images ? memory::desc(source_dims, memory::data_type::f32, any) : source_desc;
        dnnl::post_ops post_ops;
        for (const PostOp& op : node.post_ops) {
          if (op.sum)
            post_ops.append_sum(1.0f);
          else
            post_ops.append_eltwise(1.0f, op.algorithm, op.alpha, op.beta);
        }
        dnnl::primitive_attr attributes;
        attributes.set_post_ops(post_ops);
        const memory::dims dilation{node.dilation[0] - 1, node.dilation[1] - 1};
        const dnnl::convolution_forward::desc conv_desc(
            dnnl::prop_kind::forward_inference, dnnl::algorithm::convolution_direct, src_desc,
            memory::desc(weight_dims, memory::data_type::f32, any), plain_desc({out_channels}, memory::format_tag::x),
            dst_desc, node.stride, dilation, node.padding, node.padding);
        const dnnl::convolution_forward::primitive_desc pd(conv_desc, attributes, engine_);
        if (reads_images) {
          descs[0] = pd.src_desc();
          if (descs[0] != images_desc) {
            buffer_of[0] = buffers.take(descs[0].get_size());
            const dnnl::reorder::primitive_desc reorder(engine_, images_desc, engine_, descs[0]);
            steps.insert(steps.begin(), Step{dnnl::reorder(reorder), true, images_value(), 0, {}});
          }
        }
        Step step{dnnl::convolution_forward(pd), false, node.source, v, {}};
        step.arguments[DNNL_ARG_WEIGHTS] = prepared_weights(node, weight_dims, pd.weights_desc());
        step.arguments[DNNL_ARG_BIAS] =
            memory(plain_desc({out_channels}, memory::format_tag::x), engine_, node.bias.data_ptr());
        steps.push_back(std::move(step));
        if (node.accumulator >= 0) {
          descs[v] = pd.dst_desc();
          buffer_of[v] = buffer_of[node.accumulator];
        } else {
          output_buffer(v, pd.dst_desc());
        }
      } else {
        const bool global = node.kind == Node::Kind::pooled;
        const memory::dims kernel = global ? memory::dims{source_dims[2], source_dims[3]} : node.kernel;
        const memory::dims stride = global ? memory::dims{1, 1} : node.stride;
        const memory::dims padding = global ? memory::dims{0, 0} : node.padding;
        memory::dims out_dims{source_dims[0], source_dims[1]};
        for (int axis = 0; axis < 2; ++axis)
          out_dims.push_back((source_dims[2 + axis] + 2 * padding[axis] - kernel[axis]) / stride[axis] + 1);
        const memory::desc dst_desc(out_dims, memory::data_type::f32, memory::format_tag::any);
        const dnnl::pooling_forward::desc pool_desc(
            dnnl::prop_kind::forward_inference,
            global ? dnnl::algorithm::pooling_avg_exclude_padding : dnnl::algorithm::pooling_max, source_desc,
            dst_desc, stride, kernel, padding, padding);
        const dnnl::pooling_forward::primitive_desc pd(pool_desc, engine_);
        if (reads_images) descs[0] = images_desc;
        steps.push_back(Step{dnnl::pooling_forward(pd), false, node.source, v, {}});
        output_buffer(v, pd.dst_desc());
        if (v == output_) {
          // Into the caller's N x C tensor by a reorder: a pool straight into the plain layout from an nhwc or
          // blocked source runs oneDNN's reference kernel.
          plan.output = memory(plain_desc(out_dims, memory::format_tag::nchw), engine_, DNNL_MEMORY_NONE);
          const dnnl::reorder::primitive_desc reorder(engine_, pd.dst_desc(), engine_, plan.output.get_desc());
          steps.push_back(Step{dnnl::reorder(reorder), true, v, output_value(), {}});
        }
      }
      release_operands(v, {node.source, node.accumulator});
    }

    plan.buffers = buffers.allocate();
    std::vector<memory> values(output_value() + 1);
    for (Value v = 0; v < count; ++v) {
      if (buffer_of[v] >= 0) values[v] = memory(descs[v], engine_, plan.buffers[buffer_of[v]].data_ptr());
    }
    if (buffer_of[0] < 0) values[0] = plan.images;
    values[images_value()] = plan.images;
    values[output_value()] = plan.output;
    for (Step& step : steps) {
      step.arguments[step.reorder ? DNNL_ARG_FROM : DNNL_ARG_SRC] = values[step.from];
      step.arguments[step.reorder ? DNNL_ARG_TO : DNNL_ARG_DST] = values[step.to];
    }
    plan.steps = std::move(steps);
    return plan;
  }

  // The weights in the layout the primitive chose, reordered once.
  memory prepared_weights(const Node& node, const memory::dims& dims, const memory::desc& desc) const {
    memory user(plain_desc(dims, node.groups > 1 ? memory::format_tag::goihw : memory::format_tag::oihw), engine_,
                node.weight.data_ptr());
    if (desc == user.get_desc()) return user;
    memory prepared(desc, engine_);
    dnnl::reorder(user, prepared).execute(stream_, user, prepared);
    stream_.wait();
    return prepared;
  }

  const std::vector<Node> nodes_;
  const Value output_;
  dnnl::engine engine_{dnnl::engine::kind::cpu, 0};
  mutable dnnl::stream stream_{engine_};
  std::mutex mutex_;
  std::map<std::vector<int64_t>, Plan> plans_;  // by N, C, H, W, channels_last
  uint64_t calls_ = 0;
};

}  // namespace

InferenceGraph::InferenceGraph() : nodes_(1) {}
InferenceGraph::~InferenceGraph() = default;

Value InferenceGraph::append(Node node) {
  const Value v = Value(nodes_.size());
  if (node.source < 0 || node.source >= v || nodes_[node.source].absorbed)
    throw std::logic_error("InferenceGraph: operand " + std::to_string(node.source) + " is not a live value");
  nodes_[node.source].last_reader = v;
  nodes_.push_back(std::move(node));
  return v;
}

InferenceGraph::Node& InferenceGraph::convolution_output(Value x, const char* operation) {
  if (x <= 0 || x >= Value(nodes_.size()) || nodes_[x].kind != Node::Kind::conv || nodes_[x].last_reader >= 0)
    throw std::logic_error(std::string("InferenceGraph::") + operation +
                           ": the operand must be a convolution's output that nothing has read yet");
  return nodes_[x];
}

Value InferenceGraph::conv(Value x, const torch::nn::Conv2dImpl& conv) {
  const auto& options = conv.options;
  torch::NoGradGuard no_grad;
  Node node;
  node.kind = Node::Kind::conv;
  node.source = x;
  node.weight = conv.weight.detach().to(torch::kFloat).clone(at::MemoryFormat::Contiguous);
  node.bias = conv.bias.defined() && conv.bias.numel() > 0
                  ? conv.bias.detach().to(torch::kFloat).clone()
                  : torch::zeros({node.weight.size(0)});
  node.kernel = pair(options.kernel_size());
  node.stride = pair(options.stride());
  node.padding = pair(c10::get<torch::ExpandingArray<2>>(options.padding()));
  node.dilation = pair(options.dilation());
  node.groups = options.groups();
  return append(std::move(node));
}

Value InferenceGraph::batch_norm(Value x, const SyncableBatchNorm2dImpl& norm) {
  Node& node = convolution_output(x, "batch_norm");
  if (node.normalized || !node.post_ops.empty())
    throw std::logic_error("InferenceGraph::batch_norm: folds only into a convolution with nothing applied yet");
  torch::NoGradGuard no_grad;
  const torch::Tensor gamma = norm.weight.detach();
  const torch::Tensor beta = norm.bias.detach();
  const torch::Tensor scale = gamma / torch::sqrt(norm.running_var.detach() + SyncableBatchNorm2dImpl::kEps);
  node.weight = (node.weight * scale.view({-1, 1, 1, 1})).contiguous();
  node.bias = ((node.bias - norm.running_mean.detach()) * scale + beta).contiguous();
  node.normalized = true;
  return x;
}

Value InferenceGraph::activate(Value x, const char* operation, const PostOp& activation) {
  Node& node = convolution_output(x, operation);
  if (node.activated())
    throw std::logic_error(std::string("InferenceGraph::") + operation + ": the convolution is already activated");
  node.post_ops.push_back(activation);
  return x;
}

Value InferenceGraph::hardtanh(Value x, double low, double high) {
  return activate(x, "hardtanh", {false, dnnl::algorithm::eltwise_clip, float(low), float(high)});
}

Value InferenceGraph::relu(Value x) { return activate(x, "relu", {false, dnnl::algorithm::eltwise_relu, 0.0f, 0.0f}); }

Value InferenceGraph::max_pool(Value x, int64_t kernel, int64_t stride, int64_t padding) {
  Node node;
  node.kind = Node::Kind::max_pool;
  node.source = x;
  node.kernel = {kernel, kernel};
  node.stride = {stride, stride};
  node.padding = {padding, padding};
  return append(std::move(node));
}

Value InferenceGraph::add(Value a, Value b) {
  const auto can_take_sum = [&](Value v) {
    const Node& node = nodes_[v];
    return v > 0 && node.kind == Node::Kind::conv && node.last_reader < 0 && !node.activated() && node.accumulator < 0;
  };
  if (a <= 0 || b <= 0 || a >= Value(nodes_.size()) || b >= Value(nodes_.size()) || a == b)
    throw std::logic_error("InferenceGraph::add: operands must be two values other than the input");
  const Value producer = can_take_sum(a) && (!can_take_sum(b) || a > b) ? a : b;
  const Value accumulator = producer == a ? b : a;
  Node& node = convolution_output(producer, "add");
  if (!can_take_sum(producer) || nodes_[accumulator].absorbed || nodes_[accumulator].last_reader >= producer)
    throw std::logic_error("InferenceGraph::add: needs a convolution traced after every reader of the other operand");
  nodes_[accumulator].last_reader = producer;
  nodes_[accumulator].absorbed = true;
  node.accumulator = accumulator;
  node.post_ops.push_back({true});
  return producer;
}

Value InferenceGraph::pooled(Value x) {
  Node node;
  node.kind = Node::Kind::pooled;
  node.source = x;
  return append(std::move(node));
}

std::function<torch::Tensor(const torch::Tensor&)> InferenceGraph::build(Value output) {
  if (output <= 0 || output >= Value(nodes_.size()) || nodes_[output].kind != Node::Kind::pooled)
    throw std::logic_error("InferenceGraph::build: the output must be pooled()");
  auto compiled = std::make_shared<CompiledGraph>(std::move(nodes_), output);
  return [compiled](const torch::Tensor& images) { return (*compiled)(images); };
}

}  // namespace ile::encoders
