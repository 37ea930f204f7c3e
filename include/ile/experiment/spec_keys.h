#pragma once
#include "ile/experiment/spec.h"
#include "ile/runtime/threads.h"

#include <limits>
#include <sstream>
#include <string>
#include <vector>

// Every key of an ExperimentSpec, defined once: its name, its help, what it accepts beyond its type and what its
// value does to a run. The command line registers its --section.key flags (and config-file keys) and writes the
// README's key table from this list; to_json and from_json convert with it, validate() checks each key's rule
// with it, and resume, rendezvous and reports compare configs with it (config_differences).
namespace ile::experiment {

// The numbers a key accepts (its type's range when unbounded); a whole-number type accepts whole ones only.
struct Bounds {
  double low = -std::numeric_limits<double>::infinity();
  double high = std::numeric_limits<double>::infinity();
  bool open_low = false;   // `low` itself is refused
  bool open_high = false;  // `high` itself is refused
  bool contains(double value) const {
    return value >= low && value <= high && !(open_low && value == low) && !(open_high && value == high);
  }
  std::string text() const {  // "[0, 1000]" or "(0, 1000]"
    return (open_low ? "(" : "[") + number(low) + ", " + number(high) + (open_high ? ")" : "]");
  }
  static std::string number(double value) {  // in full: 4294967295, not 4.29497e+09
    std::ostringstream out;
    out.precision(15);
    out << value;
    return out.str();
  }
};

// What a key's value does to a run.
enum class Effect {
  results,    // changes what a run computes: a resumed run, a finished run read back and the ranks of one world
              // must agree on it
  seed,       // a seed: changes results, but runs that differ only in seeds are repetitions of one experiment
              // (--seeds moves each seed key by the repetition's index)
  protocol,   // how the ranks share the work: changes no result, but ranks that differ in it cannot work together
  placement,  // where results go, how often they are saved, how ranks meet: changes nothing of a run
};

struct Key {
  const char* section;
  const char* name;
  const char* help;
  Bounds bounds = {};                 // numbers
  std::vector<std::string> choices = {};  // texts: the accepted ones (empty: any text); named values: NamedValue's
  // texts: why `text` is refused, empty when it is accepted (for rules a list of choices cannot say)
  std::string (*check)(const std::string& text) = nullptr;
  Effect effect = Effect::results;
  const char* formerly = nullptr;      // the path that configs of an earlier ILE recorded it under
  const char* absent_means = nullptr;  // JSON: what configs recorded before the key existed ran with
  const char* accepts = nullptr;       // for the key table, where the bounds or choices do not say it
  std::string path() const { return std::string(section) + "." + name; }  // "train.head_lr"

  Key with(Effect e) const { return copy([e](Key& k) { k.effect = e; }); }
  Key accepting(const char* text) const { return copy([text](Key& k) { k.accepts = text; }); }
  // A key added later: configs without it ran with `value` (JSON), those of `path` recorded it there.
  Key recorded_since(const char* value, const char* path = nullptr) const {
    return copy([value, path](Key& k) { k.absent_means = value, k.formerly = path; });
  }

 private:
  template <typename Change>
  Key copy(Change change) const {
    Key k = *this;
    change(k);
    return k;
  }
};

// A key whose value is one of a few names: how a text parses (std::invalid_argument naming the choices
// otherwise), how a value is named, and the names. One specialisation per type; every other type is not named.
template <typename T>
struct NamedValue {
  static constexpr bool named = false;
};
template <>
struct NamedValue<Variant> {
  static constexpr bool named = true;
  static Variant parse(const std::string& text) { return Variant::parse(text); }
  static std::string name(const Variant& value) { return value.name(); }
  static std::vector<std::string> choices() { return variant_names(); }
};
template <>
struct NamedValue<memory::Policy> {
  static constexpr bool named = true;
  static memory::Policy parse(const std::string& text) { return memory::parse_policy(text); }
  static std::string name(memory::Policy value) { return memory::policy_name(value); }
  static std::vector<std::string> choices() { return memory::policy_names(); }
};
template <>
struct NamedValue<memory::Metric> {
  static constexpr bool named = true;
  static memory::Metric parse(const std::string& text) { return memory::parse_metric(text); }
  static std::string name(memory::Metric value) { return memory::metric_name(value); }
  static std::vector<std::string> choices() { return memory::metric_names(); }
};
DistSpec::Mode parse_mode(const std::string& name);  // "data" or "jobs"; 0 or 1 as configs before the typed spec
std::string mode_name(DistSpec::Mode mode);
template <>
struct NamedValue<DistSpec::Mode> {
  static constexpr bool named = true;
  static DistSpec::Mode parse(const std::string& text) { return parse_mode(text); }
  static std::string name(DistSpec::Mode value) { return mode_name(value); }
  static std::vector<std::string> choices() { return {"data", "jobs"}; }
};

// The largest data.run.
inline constexpr double kMaxDataRun = 1e6;

// run.threads, and every command's --threads.
inline constexpr const char* kThreadsHelp = runtime::kThreadsHelp;

// data.run as text: "3", "0-9" or "0,3,5-7", distinct runs in the order given; throws std::invalid_argument.
std::vector<int> parse_data_runs(const std::string& text);
std::string core50_scenario_problem(const std::string& scenario);  // data::core50_scenario's refusal, or ""

// Calls visit(key, field) for every key of `s` (an ExperimentSpec or a const one), in the order of --help.
template <typename Spec, typename Visit>
void for_each_key(Spec& s, Visit&& visit) {
  const Bounds seed{0, kMaxSeed};
  constexpr Effect placement = Effect::placement;
  auto& d = s.data;
  visit(Key{"data", "source", "fashion_mnist, manifest, core50 or mhri (ile bench mhri)", {},
            {"fashion_mnist", "manifest", "core50", "mhri"}},
        d.source);
  visit(Key{"data", "manifest", "manifest CSV (path,label,split,batch[,group]) for data.source = manifest"},
        d.manifest);
  visit(Key{"data", "root",
            "core50: folder that contains core50_128x128/ (or is it); mhri: folder of <user>/<label>/<image>"},
        d.core50.root);
  visit(Key{"data", "filelists",
            "core50: the official batches_filelists folder (or one holding the scenario folders)"},
        d.core50.filelists);
  visit(Key{"data", "scenario", "core50: ni, nc, nic, nicv2_79, nicv2_196, nicv2_391 (or nicv2_<N>)", {}, {},
            core50_scenario_problem}
            .accepting("`ni`, `nc`, `nic`, `nicv2_<N>`"),
        d.core50.scenario);
  visit(Key{"data", "run",
            "core50: run<N> of the scenario; several (0-9, or 0,3,5) are learned one after another into run-<N>/ "
            "and compared in runs.md (each a job of its own with --dist.mode jobs)",
            {0, kMaxDataRun}}
            .accepting("runs in [0, 1000000]: N, A-B or a list"),
        d.runs);
  visit(Key{"data", "label_level",
            "core50: object (50 labels, as listed) or category (10, from the path's object)", {},
            {"object", "category"}},
        d.core50.label_level);
  visit(Key{"data", "allow_missing",
            "core50: skip listed images that are missing, with a counted warning, instead of failing"},
        d.core50.allow_missing);
  visit(Key{"data", "class_names",
            "core50: names file, one per label (empty = core50_class_names.txt beside the lists or images)"},
        d.core50.class_names);
  visit(Key{"data", "pack",
            "HDF5 pack from `ile data pack` of the image folder (core50_128x128/, the mhri root or the "
            "manifest's folder): read images from it instead of files, same results"},
        d.pack);
  visit(Key{"data", "test_subsample",
            "score intermediate steps on every n-th test sample (20 = CORe50's reduced test set)", {1, 1e6}},
        d.test_subsample);
  visit(Key{"data", "full_test_at_end",
            "score the last step on the whole test set (and on the subsample, for comparison)"},
        d.full_test_at_end);
  visit(Key{"data", "dir", "folder of the Fashion-MNIST IDX .gz files"}, d.fashion.dir);
  visit(Key{"data", "classes_per_batch", "fashion_mnist: new classes per batch", {1, 1e4}},
        d.fashion.classes_per_batch);
  visit(Key{"data", "train_per_class", "fashion_mnist: training images per class (0 = all)", {0, 1e7}},
        d.fashion.train_per_class);
  visit(Key{"data", "test_per_class", "fashion_mnist: test images per class (0 = all)", {0, 1e7}},
        d.fashion.test_per_class);
  visit(Key{"data", "seed", "fashion_mnist: seed of the in-batch shuffle", seed}.with(Effect::seed), d.fashion.seed);
  visit(Key{"descriptor", "kind", "raw, hc_rgb, hog, bow_orb, mobilenet_v2, resnet50 or vgg16", {},
            descriptors::descriptor_kinds()},
        s.descriptor.kind);
  visit(Key{"descriptor", "size",
            "resize side before describing (0 = the kind's default: raw as stored, hog 64, bow_orb 128)", {0, 4096}},
        s.descriptor.size);
  visit(Key{"descriptor", "vocabulary", "bow_orb: vocabulary from `ile vocab build`"}, s.descriptor.vocabulary);
  auto& e = s.descriptor.encoder;
  visit(Key{"encoder", "weights",
            "CNN kinds: ILE weight file from scripts/convert_torchvision.py (empty = seeded random init)"},
        e.weights);
  visit(Key{"encoder", "input_size", "CNN kinds: input side in pixels", {32, 1024}}, e.input_size);
  visit(Key{"encoder", "normalize", "CNN kinds: L2-normalise embeddings"}, e.normalize);
  visit(Key{"encoder", "gap512", "vgg16: embed the pooled conv features (512) instead of fc7 (4096)"}, e.gap512);
  visit(Key{"encoder", "channels_last", "CNN kinds: channels_last memory layout (faster on CPU, same results)"},
        e.channels_last);
  visit(Key{"encoder", "optimize_inference",
            "CNN kinds: describe with the network compiled to oneDNN primitives (BatchNorm folded, "
            "activations and residual sums fused into the convolutions; mobilenet_v2 and resnet50; about "
            "1.7-2x faster than eager mobilenet_v2, embeddings differ by float rounding)"},
        e.optimize_inference);
  visit(Key{"encoder", "batch_size", "CNN kinds: images per forward pass", {1, 1e5}}, e.batch_size);
  visit(Key{"learner", "variant",
            "off, off+r, inc, inc+d (memory.cap applies), inc+r, inc+d+r (finetune a CNN after each batch) "
            "or softmax (incremental softmax regression on fixed descriptors)"},
        s.variant);
  auto& f = s.train.finetune;
  visit(Key{"train", "head_epochs", "+r phase 1: epochs on the head, backbone frozen", {0, 1e5}}, f.head_epochs);
  visit(Key{"train", "head_lr", "+r phase 1: SGD learning rate", {0, 1e3, true}}, f.head_lr);
  visit(Key{"train", "all_epochs", "+r phase 2: epochs on all layers", {0, 1e5}}, f.all_epochs);
  visit(Key{"train", "all_lr", "+r phase 2: SGD learning rate", {0, 1e3, true}}, f.all_lr);
  visit(Key{"train", "offline_epochs", "off+r: epochs on all layers over all training data", {0, 1e5}},
        s.train.offline_epochs);
  visit(Key{"train", "offline_lr", "off+r: SGD learning rate", {0, 1e3, true}}, s.train.offline_lr);
  visit(Key{"train", "batch_size", "views per SGD step (changes results)",
            {static_cast<double>(train::kMinBatchNormViews), 4096}},
        f.batch_size);
  visit(Key{"train", "momentum", "SGD momentum (the thesis says only SGD)", {0, 1, false, true}}, f.momentum);
  visit(Key{"train", "weight_decay", "SGD weight decay", {0, 1e3}}, f.weight_decay);
  visit(Key{"train", "seed", "seed of the minibatch order and of augmentation", seed}.with(Effect::seed), f.seed);
  visit(Key{"train", "augment", "random horizontal flips in phase 2"}, f.augment);
  visit(Key{"train", "sync_batchnorm",
            "on several ranks, phase 2 normalises with the BatchNorm statistics of the whole minibatch, as one rank "
            "would (SyncBatchNorm; its cost: `ile bench dist`); false: each rank with its slice's, so that results "
            "depend on the number of ranks"}
            .recorded_since("false", "dist.sync_batchnorm"),
        f.sync_batchnorm);
  visit(Key{"memory", "cap", "clusters kept per label, S, for the +d variants (0 = unlimited)", {0, 1e7}},
        s.memory.cap);
  visit(Key{"memory", "policy", "closest, combination or random: how a full label is shrunk"}, s.memory.policy);
  visit(Key{"memory", "metric", "euclidean, cosine or bhattacharyya"}, s.memory.metric);
  visit(Key{"memory", "k", "neighbours voting in k-NN", {1, 1e6}}, s.memory.k);
  visit(Key{"memory", "n_updates", "combination: every n-th full insert removes the worst cluster", {1, 1e9}},
        s.memory.n_updates);
  visit(Key{"memory", "unknown_distance", "predict `unknown` when the nearest centroid is farther than this (0 = off)",
            {0, 1e30}},
        s.memory.unknown_distance);
  visit(Key{"run", "seed", "seed of the random memory policy and of a CNN's random init", seed}.with(Effect::seed),
        s.seed);
  visit(Key{"run", "threads", kThreadsHelp, {runtime::kAutoThreads, 1024}}.accepting("[0, 1024], `auto`"), s.threads);
  visit(Key{"checkpoint", "every",
            "ile run / bench core50: write a checkpoint after every n batches and after the last (0 = never)",
            {0, 1e9}}.with(placement),
        s.checkpoint_every);
  visit(Key{"checkpoint", "keep", "newest checkpoints kept in output.dir/checkpoints", {1, 1e6}}.with(placement),
        s.checkpoint_keep);
  visit(Key{"output", "dir", "folder for results.json, steps.csv and accuracy.png"}.with(placement), s.output_dir);
  auto& w = s.dist.world;
  visit(Key{"dist", "world_size",
            "ranks that run this experiment together (else $WORLD_SIZE, else 1); `ile launch` sets it", {1, 65536}}
            .with(placement),
        w.world_size);
  visit(Key{"dist", "rank", "this process's rank, 0 .. world_size - 1 (else $RANK)", {0, 65535}}.with(placement),
        w.rank);
  visit(Key{"dist", "master_addr", "address of rank 0, which serves the rendezvous store (else $MASTER_ADDR)"}
            .with(placement),
        w.master_addr);
  visit(Key{"dist", "master_port", "port of the rendezvous store (else $MASTER_PORT)", {1, 65535}}.with(placement),
        w.master_port);
  visit(Key{"dist", "timeout", "seconds a rank waits for its peers at the rendezvous or in a collective before failing",
            {1, 86400}}.with(placement),
        w.timeout_seconds);
  visit(Key{"dist", "mode",
            "data: the ranks run each experiment together; jobs: each rank runs whole jobs alone (run and "
            "bench core50: the data.run runs x seeds; ablate: variants x those; forgetting: probes x those; "
            "bench mhri: folds x seeds), the next one when it is free (same results as one process running them in "
            "turn)"}
            .with(Effect::protocol),
        s.dist.mode);
}

}  // namespace ile::experiment
