#include "ile/experiment/variant.h"

#include <gtest/gtest.h>

#include <stdexcept>

namespace {

using ile::experiment::Variant;

TEST(Variant, EachNameHasItsPartsAndComesBack) {
  struct Parts {
    const char* name;
    Variant::Learning learning;
    bool capped_memory, retrains;
  };
  for (const Parts& p : {Parts{"off", Variant::Learning::offline, false, false},
                         Parts{"off+r", Variant::Learning::offline, false, true},
                         Parts{"inc", Variant::Learning::incremental, false, false},
                         Parts{"inc+d", Variant::Learning::incremental, true, false},
                         Parts{"inc+r", Variant::Learning::incremental, false, true},
                         Parts{"inc+d+r", Variant::Learning::incremental, true, true},
                         Parts{"softmax", Variant::Learning::softmax, false, false}}) {
    const Variant v = Variant::parse(p.name);
    EXPECT_EQ(v.learning, p.learning) << p.name;
    EXPECT_EQ(v.capped_memory, p.capped_memory) << p.name;
    EXPECT_EQ(v.retrains, p.retrains) << p.name;
    EXPECT_EQ(v.retrains_on, ile::learner::RetrainData::stored_views) << p.name;
    EXPECT_EQ(v.name(), p.name);
  }
  EXPECT_EQ(ile::experiment::variant_names().size(), 7U);
}

TEST(Variant, AnythingElseIsRefusedListingTheNames) {
  for (const char* name : {"", "off+d", "off+d+r", "inc+r+d", "inc+", "incd", "Inc", "inc+d+r ", "soft", "+r"}) {
    try {
      Variant::parse(name);
      ADD_FAILURE() << "'" << name << "' was accepted";
    } catch (const std::invalid_argument& e) {
      EXPECT_NE(std::string(e.what()).find("expected one of off, off+r, inc, inc+d, inc+r, inc+d+r, softmax"),
                std::string::npos)
          << e.what();
    }
  }
}

// Thesis Fig. 8.4: the three probes differ only in what +r retrains on and whether memory is capped.
TEST(Variant, TheForgettingProbesRetrainOnTheBatchTheSelectionAndAllData) {
  const auto& probes = ile::experiment::forgetting_probes();
  ASSERT_EQ(probes.size(), 3U);
  EXPECT_EQ(probes[0].variant.name(), "inc+d+r");
  EXPECT_EQ(probes[0].variant.retrains_on, ile::learner::RetrainData::batch);
  EXPECT_EQ(probes[1].variant.name(), "inc+d+r");
  EXPECT_EQ(probes[1].variant.retrains_on, ile::learner::RetrainData::stored_views);
  EXPECT_EQ(probes[2].variant.name(), "inc+r");
  EXPECT_EQ(probes[2].variant.retrains_on, ile::learner::RetrainData::stored_views);
  EXPECT_EQ(ile::experiment::ablation_variants(), (std::vector<std::string>{"off", "inc", "inc+d", "inc+r", "inc+d+r"}));
}

}  // namespace
